"""Atomic writes: a result is written under a temporary name beside it, then renamed.

A failure (an error, a full disk, Ctrl-C) never leaves half a result and never
destroys an earlier one. :class:`Staging` does this for several files at once.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ..errors import OutputError

#: Mode requested for temporary (and so result) files. The kernel takes the umask
#: off when the file is created, as for ``open()``: results are readable by others
#: where the user's files are, not 0o600 as :func:`tempfile.mkstemp` would make them,
#: and the umask is never read or changed by this process.
_REQUESTED_MODE = 0o666

_TEMP_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)


def _folder_for(path: Path) -> Path:
    """Create ``path``'s folder (and its parents) if needed."""
    folder = path.parent
    blocker = next((p for p in (folder, *folder.parents) if p.exists()), None)
    if blocker is not None and not blocker.is_dir():
        inside = "" if blocker == folder else f" cannot be created: {blocker}"
        raise OutputError(
            f"{folder}:{inside} is a file, not a folder; choose another output folder",
            parameter="out_dir",
        )
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise _unwritable(folder, err) from err
    return folder


def _unwritable(folder: Path, err: OSError) -> OutputError:
    return OutputError(
        f"{folder}: cannot write to this folder ({err.strerror or err}); choose another one",
        parameter="out_dir",
    )


def _temp_beside(path: Path) -> tuple[int, Path]:
    """Create (open for writing) a new temporary file beside ``path``."""
    folder = _folder_for(path)
    for _ in range(100):
        tmp = folder / f".{path.stem}-{secrets.token_hex(4)}{path.suffix}.part"
        try:
            return os.open(tmp, _TEMP_FLAGS, _REQUESTED_MODE), tmp
        except FileExistsError:
            continue
        except OSError as err:
            raise _unwritable(folder, err) from err
    raise OutputError(f"{folder}: cannot create a temporary file here")  # pragma: no cover


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    On any exception the temporary file is removed and ``path`` is untouched, so a
    failure never leaves half a result and never destroys an earlier one.

    Raises
    ------
    OutputError
        If the folder cannot be created or written.
    """
    path = Path(path)
    fd, tmp_path = _temp_beside(path)
    os.close(fd)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except OSError as err:
        tmp_path.unlink(missing_ok=True)
        raise OutputError(f"{path}: cannot write ({err.strerror or err})") from err
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8", newline="")


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


class Staging:
    """Write several result files all-or-nothing.

    ``add`` writes each file under a temporary name beside its destination;
    ``commit`` renames them all into place. Leaving the ``with`` block without
    committing (an error anywhere) removes the temporary files, so no result is
    left half-written and earlier results in the folder stay as they were.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with Staging() as stage:
    ...     stage.add(d / "a.txt", b"hello")
    ...     written = stage.commit()
    >>> (d / "a.txt").read_bytes()
    b'hello'
    """

    def __init__(self) -> None:
        self._temps: dict[Path, Path] = {}
        self._writers: dict[Path, Any] = {}
        self._made: list[Path] = []  # folders this staging created, deepest last

    def __enter__(self) -> Staging:
        return self

    def __exit__(self, *exc: object) -> None:
        for tmp in self._temps.values():
            tmp.unlink(missing_ok=True)
        self._temps.clear()
        if exc[0] is not None:  # failed: remove the folders made for nothing
            for folder in reversed(self._made):
                with contextlib.suppress(OSError):
                    folder.rmdir()

    def has(self, path: str | os.PathLike) -> bool:
        return Path(path) in self._temps or Path(path) in self._writers

    def add(self, path: str | os.PathLike, data: bytes | None, writer: Any = None) -> None:
        """Stage ``data`` for ``path``; or, with ``writer``, call ``writer(folder)`` on commit."""
        path = Path(path)
        if writer is not None:
            self._writers[path] = writer
            return
        missing = [p for p in (path.parent, *path.parent.parents) if not p.exists()]
        fd, tmp = _temp_beside(path)
        self._made += [p for p in reversed(missing) if p not in self._made]
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
        except OSError as err:
            tmp.unlink(missing_ok=True)
            raise OutputError(f"{path}: cannot write ({err.strerror or err})") from err
        old = self._temps.pop(path, None)
        if old is not None:
            old.unlink(missing_ok=True)
        self._temps[path] = tmp

    def commit(self) -> list[Path]:
        """Rename every staged file into place; returns the destinations."""
        done = []
        try:
            # Writers first (shared assets such as plotly.min.js): if one fails, no
            # result has been renamed into place yet.
            for path, writer in self._writers.items():
                writer(path.parent)
                done.append(path)
            for path, tmp in list(self._temps.items()):
                os.replace(tmp, path)
                del self._temps[path]
                done.append(path)
        except OSError as err:
            raise OutputError(f"cannot write results ({err.strerror or err})") from err
        return done

"""Atomic writes and all-or-nothing commits of several results into a folder.

Every file is first written under a temporary name in a hidden staging folder
inside its destination folder (``.deftransfer-tmp-<token>/``, so on the same file
system), flushed to disk, then renamed into place. :class:`Staging` does this for
a whole run:

- **All or nothing.** An error, Ctrl-C or SIGTERM before the commit leaves the
  destination folder as it was (the staging folder is removed). A crash (kill -9,
  power loss) at any moment leaves either the old ``index.html`` or a complete new
  one whose every link exists: results are renamed first, files built ``last``
  (the index) after them; a rename is atomic, so no file is ever half-written.
  SIGINT and SIGTERM are held back during the renames and take effect after them.
- **Stale temporary files are removed.** A staging folder is owned by a running
  process while it holds an ``fcntl.flock`` lock on the folder's ``.lock`` file; the
  next staging into the same folder removes every staging folder whose lock it
  can take (its owner died), and the ``.<name>-<hex>.<ext>.part`` files of older
  versions of this tool.
- **Concurrent runs serialise their commits** on ``fcntl.flock`` of the folder's
  ``.deftransfer.lock`` (there only while a commit holds it); files built ``last``
  are built under that lock, so an index can list what every run wrote.
- **Never destroy a user's file.** A destination that is one of the run's inputs
  (by identity: the same device and inode, so hard links and symbolic links count)
  is refused, naming both; an existing destination is replaced only if it is a
  previous result of this tool (by default: it says ``deftransfer`` in its first
  64 KiB; a caller can pass a stricter test, e.g. "a result for the same target").
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import re
import secrets
import shutil
import signal
import stat
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from ..errors import OutputError

#: Mode requested for temporary (and so result) files. The kernel takes the umask
#: off when the file is created, as for ``open()``: results are readable by others
#: where the user's files are, not 0o600 as :func:`tempfile.mkstemp` would make them,
#: and the umask is never read or changed by this process.
_REQUESTED_MODE = 0o666

_TEMP_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)

#: Hidden files this module keeps in an output folder.
LOCK_NAME = ".deftransfer.lock"
STAGING_PREFIX = ".deftransfer-tmp-"
_NEW_PREFIX = ".deftransfer-new-"  # a staging folder before its owner holds its lock
_OWNER_LOCK = ".lock"
#: Temporary files of earlier versions (written beside the result, no owner lock).
_LEGACY_TEMP = re.compile(r"\..+-[0-9a-z_]{8}\.(?:obj|html|npz|js|glb|pc2|mdd|png)\.part")
#: Unowned leftovers (legacy temporary files, half-made staging folders) older than
#: this (seconds) are removed; a younger one may belong to a run that is starting.
_LEFTOVER_AGE = 60.0

#: How much of an existing file :func:`previous_result` reads.
_HEAD_BYTES = 64 * 1024
_SIGNATURE = b"deftransfer"

#: ``replaces(path)``: may the existing file at ``path`` be replaced by this run?
Replaces = Callable[[Path], bool]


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


# --------------------------------------------------------------------------------------
# Staging folders and their clean-up


def _try_lock(fd: int) -> bool:
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as err:
        if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            return False
        raise
    return True


def remove_stale_temporaries(folder: str | os.PathLike) -> int:
    """Remove what dead runs of this tool left in ``folder``; returns how many entries.

    A staging folder whose owner lock can be taken belongs to no running process.
    Entries of running processes are never touched.
    """
    removed = 0
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return 0
    now = time.time()
    for entry in entries:
        name = entry.name
        try:
            if name.startswith(STAGING_PREFIX) and entry.is_dir(follow_symlinks=False):
                try:
                    fd = os.open(os.path.join(entry.path, _OWNER_LOCK), os.O_RDWR)
                except FileNotFoundError:
                    fd = None  # cannot happen for a live one (it is locked before renaming)
                try:
                    if fd is None or _try_lock(fd):
                        shutil.rmtree(entry.path, ignore_errors=True)
                        removed += 1
                finally:
                    if fd is not None:
                        os.close(fd)
            elif ((name.startswith(_NEW_PREFIX) and entry.is_dir(follow_symlinks=False))
                  or (_LEGACY_TEMP.fullmatch(name) and entry.is_file(follow_symlinks=False))):
                if now - entry.stat(follow_symlinks=False).st_mtime > _LEFTOVER_AGE:
                    if entry.is_dir(follow_symlinks=False):
                        shutil.rmtree(entry.path, ignore_errors=True)
                    else:
                        os.unlink(entry.path)
                    removed += 1
        except OSError:  # gone meanwhile, or not ours to remove: leave it
            continue
    return removed


class _StagingFolder:
    """A hidden folder inside ``folder`` holding one run's temporary files, owned
    (locked) by this process until :meth:`remove`."""

    def __init__(self, folder: Path) -> None:
        remove_stale_temporaries(folder)
        for _ in range(100):
            token = secrets.token_hex(6)
            new = folder / f"{_NEW_PREFIX}{token}"
            try:
                os.mkdir(new, 0o700)
                break
            except FileExistsError:
                continue
            except OSError as err:
                raise _unwritable(folder, err) from err
        else:  # pragma: no cover
            raise OutputError(f"{folder}: cannot create a temporary folder here")
        fd = None
        try:
            fd = os.open(new / _OWNER_LOCK, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
            fcntl.flock(fd, fcntl.LOCK_EX)
            self.path = folder / f"{STAGING_PREFIX}{token}"
            os.rename(new, self.path)  # only now can a clean-up see it, and it is locked
        except BaseException as err:
            if fd is not None:
                os.close(fd)
            shutil.rmtree(new, ignore_errors=True)
            if isinstance(err, OSError):
                raise _unwritable(folder, err) from err
            raise
        self._fd = fd
        self._count = 0

    def new_file(self, name: str) -> tuple[int, Path]:
        """Create (open for writing) a new temporary file for a result called ``name``."""
        self._count += 1
        tmp = self.path / f"{self._count}-{name}"
        try:
            return os.open(tmp, _TEMP_FLAGS, _REQUESTED_MODE), tmp
        except OSError as err:
            raise _unwritable(self.path.parent, err) from err

    def remove(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)
        with contextlib.suppress(OSError):
            os.close(self._fd)


def _write_all(fd: int, data: bytes, path: Path) -> None:
    """Write ``data`` to ``fd`` and flush it to the disk, then close ``fd``."""
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as err:
        raise OutputError(f"{path}: cannot write ({err.strerror or err})") from err


def _sync_folder(folder: Path) -> None:
    """Make the renames in ``folder`` durable (where the file system allows it)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# --------------------------------------------------------------------------------------
# Single files


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path for ``path``; rename it onto ``path`` on success.

    On any exception the temporary file is removed and ``path`` is untouched, so a
    failure never leaves half a result and never destroys an earlier one.

    Raises
    ------
    OutputError
        If the folder cannot be created or written.
    """
    path = Path(path)
    staging = _StagingFolder(_folder_for(path))
    try:
        fd, tmp_path = staging.new_file(path.name)
        os.close(fd)
        yield tmp_path
        try:
            os.replace(tmp_path, path)
        except OSError as err:
            raise OutputError(f"{path}: cannot write ({err.strerror or err})") from err
    finally:
        staging.remove()


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (flushed to disk before the rename)."""
    path = Path(path)
    staging = _StagingFolder(_folder_for(path))
    try:
        fd, tmp = staging.new_file(path.name)
        _write_all(fd, data, path)
        try:
            os.replace(tmp, path)
        except OSError as err:
            raise OutputError(f"{path}: cannot write ({err.strerror or err})") from err
    finally:
        staging.remove()


# --------------------------------------------------------------------------------------
# What may be replaced


def previous_result(path: Path) -> bool:
    """True if the file at ``path`` was written by this tool (it says so near its start)."""
    try:
        with open(path, "rb") as fh:
            return _SIGNATURE in fh.read(_HEAD_BYTES)
    except OSError:
        return False


def _identity(st: os.stat_result) -> tuple[int, int]:
    return st.st_dev, st.st_ino


def check_replaceable(
    path: Path, *, inputs: dict[tuple[int, int], tuple[str, Path]], replaces: Replaces | None
) -> None:
    """Raise :class:`OutputError` unless writing ``path`` destroys nothing of the user's.

    ``inputs`` maps (device, inode) to (role, path) of the run's input files.
    """
    try:
        st = os.stat(path)
    except (FileNotFoundError, NotADirectoryError):  # a new file (or its folder cannot be)
        if os.path.islink(path):
            raise OutputError(
                f"{path}: is a symbolic link to a missing file, not a result of deftransfer; "
                "move it away or choose another output folder", parameter="out_dir") from None
        return
    except OSError as err:
        raise OutputError(f"{path}: cannot check this file ({err.strerror or err})",
                          parameter="out_dir") from err
    hit = inputs.get(_identity(st))
    if hit is not None:
        role, source = hit
        same = "" if Path(os.path.abspath(source)) == Path(os.path.abspath(path)) else (
            " (the same file)")
        raise OutputError(
            f"{path}: is the input {role} {source}{same}; writing the result there would "
            "replace it: choose another output folder", parameter="out_dir")
    if not stat.S_ISREG(st.st_mode):
        raise OutputError(f"{path}: exists and is not a regular file; move it away or choose "
                          "another output folder", parameter="out_dir")
    if not (replaces or previous_result)(path):
        raise OutputError(
            f"{path}: exists and is not a result of deftransfer for this target; move it "
            "away or choose another output folder", parameter="out_dir")


# --------------------------------------------------------------------------------------
# Locks and signals


_REGISTRY = threading.Lock()
_THREAD_LOCKS: dict[str, threading.RLock] = {}
_HELD: dict[str, list] = {}  # real path of a folder -> [fd, depth]


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike) -> Iterator[None]:
    """Hold the output folder's lock (``fcntl.flock`` of ``folder/.deftransfer.lock``).

    Waits while another process (or thread) holds it; re-entrant in one thread. The
    holder removes the lock file when it lets go, so no lock file stays behind; a
    waiter that got the lock of a file removed meanwhile tries again on the new one.

    Raises
    ------
    OutputError
        If the lock file cannot be created.
    """
    key = os.path.realpath(folder)
    lock_path = os.path.join(key, LOCK_NAME)
    with _REGISTRY:
        rlock = _THREAD_LOCKS.setdefault(key, threading.RLock())
    with rlock:
        held = _HELD.get(key)
        if held is None:
            fd = _locked_file(lock_path, Path(folder))
            held = _HELD[key] = [fd, 0]
        held[1] += 1
        try:
            yield
        finally:
            held[1] -= 1
            if held[1] == 0:
                del _HELD[key]
                with contextlib.suppress(OSError):
                    os.unlink(lock_path)  # still ours: nobody else holds it
                os.close(held[0])  # releases the flock


def _locked_file(lock_path: str, folder: Path) -> int:
    while True:
        try:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, _REQUESTED_MODE)
        except OSError as err:
            raise _unwritable(folder, err) from err
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            try:
                same = _identity(os.stat(lock_path)) == _identity(os.fstat(fd))
            except FileNotFoundError:
                same = False
        except BaseException:
            os.close(fd)
            raise
        if same:
            return fd
        os.close(fd)  # the file was removed by the holder we waited for: lock the new one


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back (in the main thread) until the block ends, then
    deliver the first one that came to the handler that was there before."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    previous = {}
    for s in (signal.SIGINT, signal.SIGTERM):
        previous[s] = signal.signal(s, lambda signum, frame: pending.append(signum))
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        if pending:
            signal.raise_signal(pending[0])


# --------------------------------------------------------------------------------------
# Staging


class Staging:
    """Write several result files all-or-nothing (see the module notes).

    ``add`` writes each file to a staging folder inside its destination folder;
    ``add(..., last=build)`` asks for a file built at commit time, under the folder
    lock, and renamed after every other file is in place (an index of the folder);
    ``commit`` takes the folder lock, checks again that no destination is an input
    or a user's file, and renames everything into place, the ``last`` files last.
    Leaving the ``with`` block without committing (an error anywhere) removes the
    temporary files, so no result is left half-written and earlier results in the
    folder stay as they were.

    Parameters
    ----------
    inputs : iterable of (role, path)
        The run's input files (e.g. ``("pose", "poses/walk-01.obj")``): no output may
        be one of them. More can be given with :meth:`protect`.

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

    def __init__(self, inputs: Iterable[tuple[str, str | os.PathLike]] = ()) -> None:
        self._temps: dict[Path, tuple[Path, Replaces | None]] = {}
        self._writers: dict[Path, tuple[Any, Replaces | None]] = {}
        self._last: dict[Path, tuple[Callable[[], bytes], Replaces | None]] = {}
        self._staging: dict[Path, _StagingFolder] = {}
        self._inputs: dict[tuple[int, int], tuple[str, Path]] = {}
        self._made: list[Path] = []  # folders this staging created, deepest last
        self.protect(*inputs)

    def __enter__(self) -> Staging:
        return self

    def __exit__(self, *exc: object) -> None:
        for staging in self._staging.values():
            staging.remove()
        self._staging.clear()
        self._temps.clear()
        if exc[0] is not None:  # failed: remove the folders made for nothing
            for folder in reversed(self._made):
                with contextlib.suppress(OSError):
                    folder.rmdir()

    def protect(self, *inputs: tuple[str, str | os.PathLike | None]) -> None:
        """Add ``(role, path)`` input files that no output may replace (missing ones
        are skipped: they cannot be replaced)."""
        for role, path in inputs:
            if path is None:
                continue
            try:
                st = os.stat(path)
            except (OSError, ValueError):
                continue
            self._inputs.setdefault(_identity(st), (role, Path(path)))

    def has(self, path: str | os.PathLike) -> bool:
        path = Path(path)
        return path in self._temps or path in self._writers or path in self._last

    def check(self, path: str | os.PathLike, replaces: Replaces | None = None) -> None:
        """Raise :class:`OutputError` now if ``path`` may not be written (see the notes);
        lets a caller refuse before a long computation."""
        check_replaceable(Path(path), inputs=self._inputs, replaces=replaces)

    def _folder(self, path: Path) -> _StagingFolder:
        folder = path.parent
        staging = self._staging.get(folder)
        if staging is None:
            missing = [p for p in (folder, *folder.parents) if not p.exists()]
            _folder_for(path)
            self._made += [p for p in reversed(missing) if p not in self._made]
            staging = self._staging[folder] = _StagingFolder(folder)
        return staging

    def add(self, path: str | os.PathLike, data: bytes | None, writer: Any = None, *,
            replaces: Replaces | None = None, last: Callable[[], bytes] | None = None) -> None:
        """Stage ``data`` for ``path``.

        With ``writer``, call ``writer(folder)`` on commit instead (before any rename;
        it writes ``path`` itself, atomically). With ``last``, call ``last()`` on commit,
        under the folder lock (before any rename: it sees the folder as other runs left
        it), and rename what it returns onto ``path`` after every other file.
        ``replaces(path)`` says whether an existing file there may be replaced (default:
        :func:`previous_result`).
        """
        path = Path(path)
        self.check(path, replaces)
        if writer is not None:
            self._writers[path] = (writer, replaces)
            return
        if last is not None:
            self._folder(path)
            self._last[path] = (last, replaces)
            return
        fd, tmp = self._folder(path).new_file(path.name)
        _write_all(fd, data, path)
        old = self._temps.pop(path, None)
        if old is not None:
            old[0].unlink(missing_ok=True)
        self._temps[path] = (tmp, replaces)

    def commit(self) -> list[Path]:
        """Rename every staged file into place (``last`` files last); returns the
        destinations.

        Raises
        ------
        OutputError
            A destination became an input or a user's file, or a rename failed.
        """
        folders = sorted({p.parent for p in (*self._temps, *self._writers, *self._last)})
        done = []
        with contextlib.ExitStack() as locks:
            for folder in folders:
                _folder_for(folder / "x")
                locks.enter_context(folder_lock(folder))
            for group in (self._writers, self._temps, self._last):
                for path, (_, replaces) in group.items():
                    self.check(path, replaces)
            # Files built last are built now, under the lock and before any rename:
            # nobody else changes the folder until we let go, and if building one
            # fails, nothing has been renamed yet.
            built = []
            for path, (build, _) in self._last.items():
                fd, tmp = self._folder(path).new_file(path.name)
                _write_all(fd, build(), path)
                built.append((path, tmp))
            try:
                with _signals_held():
                    # Writers first (shared assets such as plotly.min.js): if one fails,
                    # no result has been renamed into place yet.
                    for path, (writer, _) in self._writers.items():
                        writer(path.parent)
                        done.append(path)
                    for path, (tmp, _) in list(self._temps.items()):
                        os.replace(tmp, path)
                        del self._temps[path]
                        done.append(path)
                    for folder in folders:
                        _sync_folder(folder)
                    for path, tmp in built:  # the index last: every file it links is there
                        os.replace(tmp, path)
                        del self._last[path]
                        done.append(path)
                    for folder in folders:
                        _sync_folder(folder)
            except OSError as err:
                raise OutputError(f"cannot write results ({err.strerror or err})") from err
        return done

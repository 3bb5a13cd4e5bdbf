"""Atomic writes: a file is written under a temporary name beside its destination, then
renamed into place, so no file is ever half-written.

Temporary files are made in a hidden staging folder inside the destination folder
(``.deftransfer-tmp-<token>/``, so on the same file system), flushed to disk, then
renamed. A staging folder is owned by a running process while it holds an
``fcntl.flock`` lock on the folder's ``.lock`` file; the next staging into the same
folder removes every staging folder whose lock it can take (its owner died), and
the ``.<name>-<hex>.<ext>.part`` files of older versions of this tool.

:func:`write_bytes_atomic` writes one file this way (the format writers'
``write_*`` functions use it). A command's output folder is written only through
:mod:`deftransfer.io.commit`, which stages all of a run's files in these folders
and commits them together.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import re
import secrets
import shutil
import time
from pathlib import Path

from ..errors import OutputError

#: Mode requested for temporary (and so result) files. The kernel takes the umask
#: off when the file is created, as for ``open()``: results are readable by others
#: where the user's files are, not 0o600 as :func:`tempfile.mkstemp` would make them,
#: and the umask is never read or changed by this process.
REQUESTED_MODE = 0o666

_TEMP_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)

#: The hidden staging folders this module makes in a destination folder.
STAGING_PREFIX = ".deftransfer-tmp-"
_NEW_PREFIX = ".deftransfer-new-"  # a staging folder before its owner holds its lock
_OWNER_LOCK = ".lock"
#: Temporary files of earlier versions (written beside the result, no owner lock).
_LEGACY_TEMP = re.compile(r"\..+-[0-9a-z_]{8}\.(?:obj|html|npz|js|glb|pc2|mdd|png)\.part")
#: Unowned leftovers (legacy temporary files, half-made staging folders) older than
#: this (seconds) are removed; a younger one may belong to a run that is starting.
_LEFTOVER_AGE = 60.0


def folder_for(path: Path) -> Path:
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
        raise unwritable(folder, err) from err
    return folder


def unwritable(folder: Path, err: OSError) -> OutputError:
    """The error for a folder in which ``err`` stopped a file being made."""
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


class StagingFolder:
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
                raise unwritable(folder, err) from err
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
                raise unwritable(folder, err) from err
            raise
        self._fd = fd
        self._count = 0

    def new_file(self, name: str) -> tuple[int, Path]:
        """Create (open for writing) a new temporary file for a result called ``name``."""
        self._count += 1
        tmp = self.path / f"{self._count}-{name}"
        try:
            return os.open(tmp, _TEMP_FLAGS, REQUESTED_MODE), tmp
        except OSError as err:
            raise unwritable(self.path.parent, err) from err

    def remove(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)
        with contextlib.suppress(OSError):
            os.close(self._fd)


def write_synced(fd: int, data: bytes, path: Path) -> None:
    """Write ``data`` to ``fd`` and flush it to the disk, then close ``fd``."""
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as err:
        raise OutputError(f"{path}: cannot write ({err.strerror or err})") from err


def sync_folder(folder: Path) -> None:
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


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (flushed to disk before the rename)."""
    path = Path(path)
    staging = StagingFolder(folder_for(path))
    try:
        fd, tmp = staging.new_file(path.name)
        write_synced(fd, data, path)
        try:
            os.replace(tmp, path)
        except OSError as err:
            raise OutputError(f"{path}: cannot write ({err.strerror or err})") from err
    finally:
        staging.remove()

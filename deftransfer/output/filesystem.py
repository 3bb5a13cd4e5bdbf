"""The one file-system seam every write of :mod:`deftransfer.output` goes through
(:data:`FILES`, a :class:`FileSystem`), and what writes through it: open result files
whose failures are one line (:func:`write_error`), flushes, and renames into place.

A test puts a subclass of :class:`FileSystem` in place of :data:`FILES` to make a write
fail or a process stop at an exact call (a full disk, a kill during a commit).

Portable to Windows: folders are flushed to disk only where the system can open them
(:func:`sync_folder`); a destination that another program holds open (Windows refuses
to replace it) is tried again for a moment (:func:`replace_file`).
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

from ..errors import OutputError


class FileSystem:
    """The file-system calls that write results: those of :mod:`os`, one method each.

    Everything :mod:`deftransfer.output` writes, flush, close or rename
    goes through :data:`FILES`, an instance of this class, so that a test can put a
    subclass in its place (``monkeypatch.setattr(filesystem, "FILES", ...)``) that fails the
    n-th write with ``ENOSPC`` or kills the process after a commit's k-th rename. Nothing
    else replaces it.
    """

    def open(self, path, flags: int, mode: int = 0o777) -> int:
        return os.open(path, flags, mode)

    def write(self, fd: int, data) -> int:
        return os.write(fd, data)

    def read(self, fd: int, size: int) -> bytes:
        return os.read(fd, size)

    def fsync(self, fd: int) -> None:
        os.fsync(fd)

    def close(self, fd: int) -> None:
        os.close(fd)

    def mkdir(self, path, mode: int = 0o777) -> None:
        os.mkdir(path, mode)

    def link(self, src, dst, *, follow_symlinks: bool = True) -> None:
        os.link(src, dst, follow_symlinks=follow_symlinks)

    def unlink(self, path) -> None:
        os.unlink(path)

    def replace(self, src, dst) -> None:
        """Put a file in place, replacing what is there (``os.replace``)."""
        os.replace(src, dst)

    def rename(self, src, dst) -> None:
        """Rename to a new name (``os.rename``)."""
        os.rename(src, dst)


#: The file-system calls of every write (see :class:`FileSystem`).
FILES = FileSystem()


#: The fix a write error's message gives, by its cause (``errno``); others: the default.
_FIXES = {
    errno.ENOSPC: "free some space or choose another output folder",
    getattr(errno, "EDQUOT", errno.ENOSPC): "free some space or choose another output folder",
    errno.EROFS: "the file system is read-only: choose another output folder",
    errno.EACCES: "check the folder's permissions or choose another output folder",
    errno.EPERM: "check the folder's permissions or choose another output folder",
    errno.EIO: "the disk reported an error: check it, or choose another output folder",
}
_FIX = "choose another output folder"
#: Causes of a failed write that another try would not mend.
NO_SPACE = {errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC), errno.EIO, errno.EROFS}


def write_error(path: str | os.PathLike, err: OSError) -> OutputError:
    """The one-line error of a write, flush, close or rename of ``path`` that failed
    with ``err``: the file, the cause and the fix.

    >>> print(write_error("a", OSError(errno.ENOSPC, "No space left on device")))
    a: cannot write (No space left on device); free some space or choose another output folder
    """
    return OutputError(f"{path}: cannot write ({err.strerror or err}); "
                       f"{_FIXES.get(err.errno, _FIX)}", parameter="out_dir")


def write_all(fd: int, data) -> None:
    """Write all of ``data`` to ``fd`` (``os.write`` may write only a part)."""
    view = memoryview(data).cast("B")
    while view:
        view = view[FILES.write(fd, view):]


def unwritable(folder: Path, err: OSError) -> OutputError:
    """The error for a folder in which ``err`` stopped a file being made."""
    fix = _FIXES.get(err.errno, _FIX).replace("another output folder", "another one")
    return OutputError(f"{folder}: cannot write to this folder ({err.strerror or err}); {fix}",
                       parameter="out_dir")


def write_synced(fd: int, data: bytes, path: Path) -> None:
    """Write ``data`` to ``fd`` and flush it to the disk, then close ``fd``.

    Raises
    ------
    OutputError
        A write, the flush or the close failed (:func:`write_error`, naming ``path``).
    """
    try:
        write_all(fd, data)
        FILES.fsync(fd)
    except OSError as err:
        with contextlib.suppress(OSError):
            os.close(fd)
        raise write_error(path, err) from err
    try:
        FILES.close(fd)
    except OSError as err:
        raise write_error(path, err) from err


class _Raw(io.RawIOBase):
    """An open file descriptor whose writes, reads and close go through :data:`FILES`."""

    def __init__(self, fd: int, close: Callable[[int], None] | None = None) -> None:
        self._fd, self._close = fd, close

    def fileno(self) -> int:
        return self._fd

    def readable(self) -> bool:
        return True

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def write(self, data) -> int:
        return FILES.write(self._fd, data)

    def readinto(self, buffer) -> int:
        data = FILES.read(self._fd, len(buffer))
        buffer[: len(data)] = data
        return len(data)

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        return os.lseek(self._fd, offset, whence)

    def tell(self) -> int:
        return os.lseek(self._fd, 0, os.SEEK_CUR)

    def close(self) -> None:
        if self.closed:
            return
        try:
            (self._close or FILES.close)(self._fd)  # the descriptor is gone even if this fails
        finally:
            super().close()


class _Guarded:
    """A buffered file of a result ``path`` whose every failed write, read, seek, flush
    or close is :func:`write_error` (after which the file is closed, unfinished)."""

    path: Path
    raw: _Raw

    def _failed(self, err: OSError) -> OutputError:
        self.discard()
        return write_error(self.path, err)

    def write(self, data) -> int:
        try:
            return super().write(data)
        except OSError as err:
            raise self._failed(err) from err

    def read(self, size: int = -1) -> bytes:
        try:
            return super().read(size)
        except OSError as err:
            raise self._failed(err) from err

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        try:
            return super().seek(offset, whence)
        except OSError as err:
            raise self._failed(err) from err

    def flush(self) -> None:
        try:
            super().flush()
        except OSError as err:
            raise self._failed(err) from err

    def discard(self) -> None:
        """Close without flushing (the run failed: the file is removed with its folder)."""
        if not self.raw.closed:
            with contextlib.suppress(OSError):
                self.raw.close()


class StagedFile(_Guarded, io.BufferedWriter):
    """A staged result file (:meth:`deftransfer.output.commit.Staging.open`), open for binary
    writing: ``close`` flushes it to the disk; a failed write, flush or close raises
    :class:`OutputError` naming the result. ``name`` is the temporary file's path (in
    the staging folder); :meth:`scratch` gives a scratch file beside it."""

    def __init__(self, fd: int, tmp: Path, path: Path,
                 scratch: Callable[[str], BinaryIO]) -> None:
        super().__init__(_Raw(fd), buffer_size=1 << 20)
        self.tmp, self.path, self._scratch = tmp, path, scratch

    @property
    def name(self) -> str:  # the raw file's would be the descriptor
        return str(self.tmp)

    def scratch(self) -> BinaryIO:
        """A scratch file for this result's parts (see
        :meth:`deftransfer.output.atomic.StagingFolder.scratch`)."""
        return self._scratch(self.path.name)

    def close(self) -> None:
        if self.closed:
            return
        try:
            self.flush()
            FILES.fsync(self.fileno())
            super().close()
        except OSError as err:
            raise self._failed(err) from err


class ScratchFile(_Guarded, io.BufferedRandom):
    """A scratch file of :meth:`deftransfer.output.atomic.StagingFolder.scratch`, read
    and written; its failures name the result it is for (``path``)."""

    def __init__(self, fd: int, tmp: Path, path: Path) -> None:
        # (closed by os.close: what it held is read back before, so a failing close
        # loses nothing)
        super().__init__(_Raw(fd, close=os.close), buffer_size=1 << 20)
        self.tmp, self.path = tmp, path

    def close(self) -> None:
        if self.closed:
            return
        self.discard()  # nothing of it is kept
        with contextlib.suppress(OSError):
            FILES.unlink(self.tmp)
        super().close()


#: Whether a folder can be opened to flush its entries (Windows opens no folder with
#: ``os.open``, and its file systems need no such flush).
FOLDER_SYNC = os.name != "nt"


def sync_folder(folder: Path) -> None:
    """Make the renames in ``folder`` durable (where the system allows it)."""
    if not FOLDER_SYNC:
        return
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


#: How long (seconds) :func:`replace_file` keeps trying a destination another program
#: holds open, and the pause between tries.
REPLACE_PATIENCE = 2.0
_REPLACE_PAUSE = 0.1  # (seconds, see above)


def replace_file(tmp: Path, path: Path) -> None:
    """``os.replace(tmp, path)``; a destination that another program has open (Windows
    refuses to replace it: PermissionError) is tried again for up to
    :data:`REPLACE_PATIENCE` seconds.

    Raises
    ------
    OutputError
        One line naming ``path``, the problem and the fix.
    """
    deadline = time.monotonic() + REPLACE_PATIENCE
    while True:
        try:
            FILES.replace(tmp, path)
            return
        except PermissionError as err:
            if time.monotonic() >= deadline:
                raise OutputError(
                    f"{path}: cannot be replaced ({err.strerror or err}); if another program "
                    "has it open (a viewer, an editor, a file sync), close it and run the "
                    "command again, else check the folder's permissions") from err
            time.sleep(_REPLACE_PAUSE)
        except OSError as err:
            raise write_error(path, err) from err

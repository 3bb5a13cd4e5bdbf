"""Atomic writes: a file is written under a temporary name beside its destination, then
renamed into place, so no file is ever half-written.

Temporary files are made in a hidden staging folder inside the destination folder
(``.deftransfer-tmp-<token>/``, so on the same file system), flushed to disk, then
renamed. A staging folder is owned by a running process while it holds a lock on
the folder's ``.lock`` file (:func:`lock_file`); the next staging into the same folder
removes every staging folder whose lock it can take (its owner died), and the
``.<name>-<hex>.<ext>.part`` files of older versions of this tool.

Portable to Windows: nothing POSIX-only is imported at module level; locks are
``fcntl.flock`` where it exists (Linux, macOS) and ``msvcrt.locking`` elsewhere
(Windows); folders are flushed to disk only where the system can open them
(:func:`sync_folder`); a destination that another program holds open (Windows
refuses to replace it) is tried again for a moment (:func:`replace_file`).

:func:`write_bytes_atomic` writes one file this way (the format writers'
``write_*`` functions use it). A command's output folder is written only through
:mod:`deftransfer.output.commit`, which stages all of a run's files in these folders
and commits them together.

Every call that writes a file or renames one goes through :data:`FILES` (a
:class:`FileSystem`): the one seam where a test makes a write fail or a process stop
at an exact call (a full disk, a kill during a commit). A failed write is one
:class:`~deftransfer.errors.OutputError` naming the file, its cause and the fix
(:func:`write_error`).
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import os
import re
import secrets
import shutil
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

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
#: The commit record a staging folder holds from just before its commit's first rename
#: (see :meth:`StagingFolder.write_record`), and its format tag.
COMMIT_RECORD = "commit.json"
COMMIT_FORMAT = "deftransfer-commit-1"
_RECORD_LIMIT = 64 << 20  # bytes read of a record (a rename is a few dozen)
#: Unowned leftovers (legacy temporary files, half-made staging folders) older than
#: this (seconds) are removed; a younger one may belong to a run that is starting.
_LEFTOVER_AGE = 60.0


class FileSystem:
    """The file-system calls that write results: those of :mod:`os`, one method each.

    Everything this module and :mod:`deftransfer.output.commit` write, flush, close or rename
    goes through :data:`FILES`, an instance of this class, so that a test can put a
    subclass in its place (``monkeypatch.setattr(atomic, "FILES", ...)``) that fails the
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
_NO_SPACE = {errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC), errno.EIO, errno.EROFS}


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
    fix = _FIXES.get(err.errno, _FIX).replace("another output folder", "another one")
    return OutputError(f"{folder}: cannot write to this folder ({err.strerror or err}); {fix}",
                       parameter="out_dir")


# --------------------------------------------------------------------------------------
# Staging folders and their clean-up


def lock_file(fd: int, *, wait: bool = True) -> bool:
    """Take an exclusive lock on the open file ``fd``, held until it is closed; with
    ``wait=False`` return False at once if another holder has it.

    ``fcntl.flock`` where it exists (Linux, macOS); else ``msvcrt.locking`` of the
    file's first byte (Windows), polled while it is held elsewhere; else (a system with
    neither) no lock: one run at a time into a folder is then up to the user.
    """
    try:
        import fcntl
    except ImportError:
        fcntl = None
    if fcntl is not None:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except OSError as err:
            if not wait and err.errno in _HELD_ERRNOS:
                return False
            raise
        return True
    try:
        import msvcrt
    except ImportError:  # pragma: no cover - neither POSIX nor Windows
        return True
    while True:
        os.lseek(fd, 0, os.SEEK_SET)  # msvcrt locks bytes from the current position
        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
            return True
        except OSError as err:
            if err.errno not in _HELD_ERRNOS:
                raise
        if not wait:
            return False
        time.sleep(_LOCK_POLL)


#: What a lock held elsewhere raises (flock: EWOULDBLOCK; msvcrt: EACCES or EDEADLOCK).
_HELD_ERRNOS = {errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES,
                getattr(errno, "EDEADLOCK", errno.EDEADLK)}
#: Seconds between tries of a lock that ``msvcrt`` cannot wait for.
_LOCK_POLL = 0.05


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
                if fd is not None:
                    free = lock_file(fd, wait=False)
                    os.close(fd)  # before removing: Windows removes no open file
                    if not free:
                        continue
                if os.path.exists(os.path.join(entry.path, COMMIT_RECORD)):
                    continue  # an interrupted commit: output.commit finishes it, under its lock
                shutil.rmtree(entry.path, ignore_errors=True)
                removed += 1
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
        for _ in range(10):
            new = self._new_folder(folder)
            self.path = folder / f"{STAGING_PREFIX}{new.name[len(_NEW_PREFIX):]}"
            fd = self._owned(new, folder)
            if fd is not None:
                break
        else:  # pragma: no cover
            raise OutputError(f"{folder}: cannot create a temporary folder here")
        self._fd = fd
        self._count = 0

    @staticmethod
    def _new_folder(folder: Path) -> Path:
        for _ in range(100):
            new = folder / f"{_NEW_PREFIX}{secrets.token_hex(6)}"
            try:
                FILES.mkdir(new, 0o700)
                return new
            except FileExistsError:
                continue
            except OSError as err:
                raise unwritable(folder, err) from err
        raise OutputError(f"{folder}: cannot create a temporary folder here")  # pragma: no cover

    def _owned(self, new: Path, folder: Path) -> int | None:
        """Lock ``new``'s owner lock and rename it to :attr:`path`; the lock's descriptor,
        or None if a clean-up removed the folder meanwhile (only on Windows)."""
        fd = None
        try:
            fd = FILES.open(new / _OWNER_LOCK, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
            lock_file(fd)
            try:
                FILES.rename(new, self.path)  # only now can a clean-up see it, and it is locked
            except PermissionError:
                # Windows renames no folder holding an open file: let go of the lock for
                # the rename, then take it again. A clean-up may remove the folder in
                # between (it looks dead): then the caller starts again.
                os.close(fd)
                fd = None
                FILES.rename(new, self.path)
                try:
                    fd = os.open(self.path / _OWNER_LOCK, os.O_RDWR)
                except FileNotFoundError:
                    return None
                lock_file(fd)
                if not (self.path / _OWNER_LOCK).exists():
                    os.close(fd)
                    return None
            return fd
        except BaseException as err:
            if fd is not None:
                os.close(fd)
            shutil.rmtree(new, ignore_errors=True)
            if isinstance(err, OSError):
                raise unwritable(folder, err) from err
            raise

    def new_file(self, name: str, *, readable: bool = False) -> tuple[int, Path]:
        """Create (open for writing, and reading if ``readable``) a new temporary file for
        a result called ``name``."""
        self._count += 1
        tmp = self.path / f"{self._count}-{name}"
        flags = _TEMP_FLAGS & ~os.O_WRONLY | os.O_RDWR if readable else _TEMP_FLAGS
        try:
            return FILES.open(tmp, flags, REQUESTED_MODE), tmp
        except OSError as err:
            raise unwritable(self.path.parent, err) from err

    def scratch(self, name: str) -> BinaryIO:
        """A scratch file for a result called ``name`` (read and written, through
        :data:`FILES`; removed when closed, and with the folder)."""
        fd, tmp = self.new_file(f"{name}.scratch", readable=True)
        return ScratchFile(fd, tmp, self.path.parent / name)

    def write_record(self, renames: list[tuple[Path, Path]], *,
                     replaced: dict[Path, str] | None = None, primary: Path | None = None,
                     secondaries: tuple[Path, ...] = (), undo: bool = False) -> None:
        """Write (atomically, flushed to disk) the commit record: the renames, staged file
        to destination in the folder, that a commit is about to do; ``replaced``, the
        names of the copies kept of the files they replace (so they can be undone).

        A commit into several folders has a record in each; the first folder's (the
        primary's, which names the ``secondaries``' staging folders) decides for all,
        and is written last: a secondary's record names its ``primary`` staging folder
        and counts only once that one has its record. From then on the commit is
        decided: if this process dies before it has done the renames, the next command
        that touches the folder does them (:mod:`deftransfer.output.commit`); ``undo`` (in
        the primary's record) says it is being undone instead."""
        record: dict = {"format": COMMIT_FORMAT,
                        "renames": [[tmp.name, dest.name] for tmp, dest in renames]}
        if replaced is not None:
            record["replaced"] = {dest.name: name for dest, name in replaced.items()}
        if primary is not None:
            record["primary"] = os.path.relpath(primary, self.path.parent)
        if secondaries:
            record["secondaries"] = [os.path.relpath(s, self.path.parent) for s in secondaries]
        if undo:
            record["undo"] = True
        self.write_json(COMMIT_RECORD, record)

    def write_json(self, name: str, obj: dict) -> None:
        """Write ``obj`` as the staging folder's file ``name``, atomically, flushed to
        disk (a commit record, or the record of its undoing)."""
        fd, tmp = self.new_file(name)
        write_synced(fd, json.dumps(obj).encode(), self.path.parent / COMMIT_RECORD)
        try:
            if os.path.lexists(self.path / name):  # (os.rename replaces nothing on Windows)
                FILES.replace(tmp, self.path / name)
            else:
                FILES.rename(tmp, self.path / name)
        except OSError as err:
            raise write_error(self.path.parent / COMMIT_RECORD, err) from err
        sync_folder(self.path)

    def keep_replaced(self, renames: list[tuple[Path, Path]]) -> dict[Path, str] | None:
        """Keep a copy (a hard link, in this folder) of every destination of ``renames``
        (staged file, destination) that is there, so that the commit can be undone;
        returns the copies' names by destination, or None where the file system makes
        no hard links (the commit then cannot be undone, only finished).

        Raises
        ------
        OutputError
            The folder cannot take another entry (a full disk).
        """
        kept = {}
        for tmp, dest in renames:
            if not os.path.lexists(dest):
                continue
            name = f"{tmp.name}.replaced"
            try:
                FILES.link(dest, self.path / name, follow_symlinks=False)
            except (NotImplementedError, OSError) as err:
                if isinstance(err, OSError) and err.errno in _NO_SPACE:
                    raise write_error(dest, err) from err
                return None
            kept[dest] = name
        return kept

    def remove(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self._fd)  # first: Windows removes no open file
        shutil.rmtree(self.path, ignore_errors=True)

    def release(self) -> None:
        """Let go of the folder without removing it (a commit record in it is left for
        the next command to finish)."""
        with contextlib.suppress(OSError):
            os.close(self._fd)


def _name(n: object) -> bool:
    """True if ``n`` is a plain file name (no folder, not "." or "..")."""
    return isinstance(n, str) and bool(n) and os.path.basename(n) == n and n not in (".", "..")


def _staging_link(n: object) -> bool:
    """True if ``n`` is a relative path to a staging folder (of another folder of the
    same commit)."""
    return (isinstance(n, str) and not os.path.isabs(n)
            and os.path.basename(n).startswith(STAGING_PREFIX))


def read_record(staging: Path) -> dict | None:
    """The commit record in the staging folder ``staging`` (see
    :meth:`StagingFolder.write_record`), checked; None if it has none (or a damaged one).
    ``primary`` and ``secondaries`` come back as paths."""
    try:
        with open(staging / COMMIT_RECORD, "rb") as fh:
            record = json.loads(fh.read(_RECORD_LIMIT))
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("format") != COMMIT_FORMAT:
        return None
    renames, replaced = record.get("renames"), record.get("replaced", {})
    primary, secondaries = record.get("primary"), record.get("secondaries", [])
    if (not isinstance(renames, list)
            or not all(isinstance(r, list) and len(r) == 2 and all(map(_name, r))
                       for r in renames)
            or not isinstance(replaced, dict)
            or not all(_name(k) and _name(v) for k, v in replaced.items())
            or not (primary is None or _staging_link(primary))
            or not (isinstance(secondaries, list) and all(map(_staging_link, secondaries)))):
        return None
    folder = staging.parent
    return {"renames": [(a, b) for a, b in renames],
            "replaced": replaced if "replaced" in record else None,
            "primary": None if primary is None else folder / primary,
            "secondaries": [folder / s for s in secondaries],
            "undo": record.get("undo") is True}


def commit_record(staging: Path) -> list[tuple[str, str]] | None:
    """The renames (staged file name, destination name) that the commit record in the
    staging folder ``staging`` lists; None if it has none (or it is not one)."""
    record = read_record(staging)
    return None if record is None else record["renames"]


def staging_folders(folder: str | os.PathLike) -> list[Path]:
    """The staging folders in ``folder`` (of running or dead runs)."""
    try:
        return sorted(Path(e.path) for e in os.scandir(folder)
                      if e.name.startswith(STAGING_PREFIX) and e.is_dir(follow_symlinks=False))
    except OSError:
        return []


@contextlib.contextmanager
def taken_over(staging: Path) -> Iterator[bool]:
    """Whether the staging folder ``staging`` belongs to no running process; while the
    block runs, this process holds its owner lock (so nobody else takes it over)."""
    try:
        fd = os.open(staging / _OWNER_LOCK, os.O_RDWR)
    except FileNotFoundError:  # never locked, or being removed
        yield True
        return
    except OSError:
        yield False
        return
    try:
        yield lock_file(fd, wait=False)
    finally:
        os.close(fd)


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

    def __init__(self, fd: int, tmp: Path, path: Path, staging: StagingFolder) -> None:
        super().__init__(_Raw(fd), buffer_size=1 << 20)
        self.tmp, self.path, self._staging = tmp, path, staging

    @property
    def name(self) -> str:  # the raw file's would be the descriptor
        return str(self.tmp)

    def scratch(self) -> BinaryIO:
        """A scratch file for this result's parts (see :meth:`StagingFolder.scratch`)."""
        return self._staging.scratch(self.path.name)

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
    """A scratch file of :meth:`StagingFolder.scratch`, read and written; its failures
    name the result it is for (``path``)."""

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
        replace_file(tmp, path)
    finally:
        staging.remove()

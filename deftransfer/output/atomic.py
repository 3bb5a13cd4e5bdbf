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
(Windows).

:func:`write_bytes_atomic` writes one file this way (the format writers'
``write_*`` functions use it). A command's output folder is written only through
:mod:`deftransfer.output.commit`, which stages all of a run's files in these folders
and commits them together.

Every call that writes a file or renames one goes through
:data:`deftransfer.output.filesystem.FILES`, the one seam where a test makes a write
fail or a process stop at an exact call; a failed write is one
:class:`~deftransfer.errors.OutputError` naming the file, its cause and the fix.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import secrets
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from ..errors import OutputError
from . import filesystem
from .filesystem import (
    NO_SPACE,
    ScratchFile,
    replace_file,
    sync_folder,
    unwritable,
    write_error,
    write_synced,
)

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
                filesystem.FILES.mkdir(new, 0o700)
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
            fd = filesystem.FILES.open(new / _OWNER_LOCK, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
            lock_file(fd)
            try:
                # only now can a clean-up see it, and it is locked
                filesystem.FILES.rename(new, self.path)
            except PermissionError:
                # Windows renames no folder holding an open file: let go of the lock for
                # the rename, then take it again. A clean-up may remove the folder in
                # between (it looks dead): then the caller starts again.
                os.close(fd)
                fd = None
                filesystem.FILES.rename(new, self.path)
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
            return filesystem.FILES.open(tmp, flags, REQUESTED_MODE), tmp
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
                filesystem.FILES.replace(tmp, self.path / name)
            else:
                filesystem.FILES.rename(tmp, self.path / name)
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
                filesystem.FILES.link(dest, self.path / name, follow_symlinks=False)
            except (NotImplementedError, OSError) as err:
                if isinstance(err, OSError) and err.errno in NO_SPACE:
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

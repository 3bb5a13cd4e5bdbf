"""All-or-nothing commits of a command's results into its output folder (``--out``).

This is the only code that touches the output folder: every command stages its
files here (each written to a temporary file by :mod:`deftransfer.output.atomic`) and
commits them together, applying the rules of
:mod:`deftransfer.output.replace_rules` to every existing file it would replace.
:class:`Staging` does this for a whole run:

- **All or nothing.** An error, Ctrl-C or SIGTERM before the commit leaves the
  destination folder as it was (the staging folder is removed). A crash (kill -9,
  power loss) at any moment leaves either the old ``index.html`` or a complete new
  one whose every link exists: results are renamed first, files built ``last``
  (the index) after them; a rename is atomic, so no file is ever half-written.
  SIGINT and SIGTERM are held back during the renames and take effect after them.
- **Commits finish.** Before its first rename a commit writes a record of its
  renames into its staging folder (flushed to disk). If it dies during them (kill -9,
  a power cut) or a rename fails (Windows: another program has the file open), the
  next command that touches the folder finds the record and does the rest of the
  renames, under the folder lock and before anything else
  (:func:`finish_interrupted_commits`), so the folder holds all of the run's results,
  pages and index. A staging folder without a record is removed, as a failed run's.
- **Write errors are one line, and undone.** A full disk (or a quota, a read-only or
  failing disk, a file that cannot be flushed or closed) stops the run with an
  :class:`~deftransfer.errors.OutputError` naming the file, the cause and the fix
  (:func:`~deftransfer.output.filesystem.write_error`). Before the record, the staging folder
  is removed; a rename that fails after it is undone with the renames before it (the
  files they replaced are kept as hard links until the commit is done), so the folder
  is as it was before the run.
- **Stale temporary files are removed** (those of dead runs: see
  :mod:`deftransfer.output.atomic`).
- **Concurrent runs serialise their commits** on a lock of the folder's
  ``.deftransfer.lock`` (``fcntl.flock``; ``msvcrt.locking`` on Windows; the file is
  there only while a commit holds it); files built ``last`` are built under that
  lock, so an index can list what every run wrote.
- **Never destroy a user's file.** A destination that is one of the run's inputs
  (by identity: the same device and inode, so hard links and symbolic links count)
  is refused, naming both; an existing destination is replaced only if it is a
  previous result of this tool (by default: it says ``deftransfer`` in its first
  64 KiB; a caller can pass a stricter test, e.g. "a result for the same target").
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from ..errors import OutputError
from ..signals import raise_waiting_stop
from . import filesystem
from .atomic import (
    REQUESTED_MODE,
    StagingFolder,
    commit_record,
    folder_for,
    lock_file,
    read_record,
    staging_folders,
    taken_over,
)
from .filesystem import StagedFile, replace_file, sync_folder, unwritable, write_error, write_synced
from .replace_rules import Replaces, check_replaceable, file_identity

#: How often a run waiting for another's folder lock tries it again (seconds): soon
#: enough to follow a commit (tens of ms), rare enough to cost nothing.
LOCK_POLL = 0.02

#: The lock file :func:`folder_lock` keeps in an output folder while it is held.
LOCK_NAME = ".deftransfer.lock"

# --------------------------------------------------------------------------------------
# Locks and signals


_REGISTRY = threading.Lock()
_THREAD_LOCKS: dict[str, threading.RLock] = {}
_HELD: dict[str, list] = {}  # real path of a folder -> [fd, depth]


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike) -> Iterator[None]:
    """Hold the output folder's lock (:func:`~deftransfer.output.atomic.lock_file` of
    ``folder/.deftransfer.lock``).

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
        # (A stop is held back while the lock is taken and counted, and while it is let
        # go: one raised between creating the file and the ``finally`` left the file
        # behind. A stop that comes while another run's lock is waited for ends the
        # wait: the lock is polled, not waited for in the system call.)
        held, counted = _HELD.get(key), False
        try:
            while not counted:  # (again if a stop came and its handler did not raise)
                with _signals_held() as stops:
                    if held is None:
                        fd = _locked_file(lock_path, Path(folder), stops)
                        if fd is not None:
                            held = _HELD[key] = [fd, 0]
                    if held is not None:
                        held[1] += 1
                        counted = True
            yield
        finally:
            if counted:
                with _signals_held():
                    held[1] -= 1
                    if held[1] == 0:
                        del _HELD[key]
                        _release(held[0], lock_path)


def _release(fd: int, lock_path: str) -> None:
    """Let go of a folder lock and remove its file."""
    if os.name == "nt":
        # Windows removes no open file: close first. The removal then fails if another
        # process opened the file meanwhile (to wait for the lock), and the file stays.
        os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(lock_path)
        return
    with contextlib.suppress(OSError):
        os.unlink(lock_path)  # still ours: nobody else holds it
    os.close(fd)  # releases the lock; a waiter sees the file gone and locks a new one


def _locked_file(lock_path: str, folder: Path, stops: list[int]) -> int | None:
    """The open, locked lock file (under :func:`_signals_held`), or None if a stop came
    (``stops``) while another holder had it."""
    while True:
        try:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, REQUESTED_MODE)
        except OSError as err:
            raise unwritable(folder, err) from err
        try:
            while not lock_file(fd, wait=False):
                if stops:
                    os.close(fd)  # (the holder removes the file when it lets go)
                    return None
                time.sleep(LOCK_POLL)
            try:
                same = file_identity(os.stat(lock_path)) == file_identity(os.fstat(fd))
            except FileNotFoundError:
                same = False
        except BaseException:
            os.close(fd)
            raise
        if same:
            return fd
        os.close(fd)  # the file was removed by the holder we waited for: lock the new one


#: The stop signals a commit holds back (SIGTERM only where the system has it).
HELD_SIGNALS = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM")
                     if hasattr(signal, name))


@contextlib.contextmanager
def _signals_held() -> Iterator[list[int]]:
    """Hold SIGINT and SIGTERM back (in the main thread) until the block ends, then
    deliver the first one that came to the handler that was there before; the block
    gets the list of those that came."""
    if threading.current_thread() is not threading.main_thread():
        yield []
        return
    pending: list[int] = []
    previous = {}
    for s in HELD_SIGNALS:
        previous[s] = signal.signal(s, lambda signum, frame: pending.append(signum))
    try:
        yield pending
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        if pending:
            signal.raise_signal(pending[0])


# --------------------------------------------------------------------------------------
# Staging


class Staging:
    """Write several result files all-or-nothing (see the module notes).

    ``add`` writes each file to a staging folder inside its destination folder (and
    ``open`` gives a file to write there a part at a time); ``add(..., last=build)``
    asks for a file built at commit time, under the folder lock, and renamed after
    every other file is in place (an index of the folder); ``commit`` takes the folder
    lock, checks again that no destination is an input or a user's file, and renames
    everything into place, the ``last`` files last. Leaving the ``with`` block without
    committing (an error anywhere) removes the temporary files, so no result is left
    half-written and earlier results in the folder stay as they were.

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
        self._last: dict[Path, tuple[Callable[[], bytes], Replaces | None]] = {}
        self._staging: dict[Path, StagingFolder] = {}
        self._inputs: dict[tuple[int, int], tuple[str, Path]] = {}
        self._made: list[Path] = []  # folders this staging created, deepest last
        self._decided: set[Path] = set()  # folders whose commit record is written
        self._open: dict[Path, StagedFile] = {}  # files of open(), written a part at a time
        self._kept: dict[Path, None] = {}  # files add(keep_same=True) found already there
        self.protect(*inputs)

    def __enter__(self) -> Staging:
        return self

    def __exit__(self, *exc: object) -> None:
        for staged in self._open.values():  # first: Windows removes no open file
            staged.discard()
        self._open.clear()
        for folder in sorted(self._staging, reverse=True):  # a commit's primary last
            staging = self._staging[folder]
            if folder in self._decided:
                staging.release()  # its record stays: the next command finishes the commit
            else:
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
            self._inputs.setdefault(file_identity(st), (role, Path(path)))

    def has(self, path: str | os.PathLike) -> bool:
        path = Path(path)
        return path in self._temps or path in self._last or path in self._kept

    def check(self, path: str | os.PathLike, replaces: Replaces | None = None) -> None:
        """Raise :class:`OutputError` now if ``path`` may not be written (see the notes);
        lets a caller refuse before a long computation."""
        check_replaceable(Path(path), inputs=self._inputs, replaces=replaces)

    def _folder(self, path: Path) -> StagingFolder:
        folder = path.parent
        staging = self._staging.get(folder)
        if staging is None:
            missing = [p for p in (folder, *folder.parents) if not p.exists()]
            folder_for(path)
            self._made += [p for p in reversed(missing) if p not in self._made]
            # (a signal between the folder's creation and its entry here would leave it
            # behind, unknown to the clean-up of this run: hold signals for both)
            with _signals_held():
                staging = self._staging[folder] = StagingFolder(folder)
        return staging

    def add(self, path: str | os.PathLike, data: bytes | None, *,
            replaces: Replaces | None = None, last: Callable[[], bytes] | None = None,
            keep_same: bool = False) -> None:
        """Stage ``data`` for ``path``.

        With ``last``, call ``last()`` on commit, under the folder lock (before any
        rename: it sees the folder as other runs left it), and rename what it returns
        onto ``path`` after every other file. With ``keep_same``, a file already at
        ``path`` with exactly ``data`` is kept as it is (a shared asset such as
        ``plotly.min.js``: no rewrite, the same modification time).
        ``replaces(path)`` says whether an existing file there may be replaced (default:
        :func:`previous_result`).
        """
        path = Path(path)
        self.check(path, replaces)
        if last is not None:
            self._folder(path)
            self._last[path] = (last, replaces)
            return
        if keep_same and _holds(path, data):
            self._kept[path] = None
            return
        fd, tmp = self._new_temp(path, replaces)
        write_synced(fd, data, path)

    def _new_temp(self, path: Path, replaces: Replaces | None) -> tuple[int, Path]:
        """A new temporary file for ``path`` in its staging folder, staged in place of an
        earlier one (removed); its descriptor and path."""
        fd, tmp = self._folder(path).new_file(path.name)
        old = self._temps.pop(path, None)
        if old is not None:
            old[0].unlink(missing_ok=True)
        self._temps[path] = (tmp, replaces)
        return fd, tmp

    def open(self, path: str | os.PathLike, *, replaces: Replaces | None = None) -> StagedFile:
        """A file to write ``path``'s content into a part at a time (a long result); it
        is staged as :meth:`add`'s data is (checked now, renamed into place by the
        commit), and must be closed (which flushes it to disk) before the commit."""
        path = Path(path)
        self.check(path, replaces)
        fd, tmp = self._new_temp(path, replaces)
        staged = StagedFile(fd, tmp, path, self._staging[path.parent].scratch)
        self._open[path] = staged
        return staged

    def sizes(self) -> dict[Path, int]:
        """The size in bytes of every staged file (not those built ``last``), by
        destination: what the folder will hold once committed."""
        return {path: tmp.stat().st_size for path, (tmp, _) in self._temps.items()}

    def commit(self) -> list[Path]:
        """Rename every staged file into place (``last`` files last); returns the
        destinations.

        Raises
        ------
        OutputError
            A destination became an input or a user's file, or a write or a rename
            failed. Before the first rename nothing has changed; a rename that fails
            after it is undone, the renames done before it too (the files they
            replaced were kept, as hard links in the staging folder), so the folder is
            as it was. Where that cannot be (no hard links there), the commit record
            stays and the next command on the folder finishes the commit.
        """
        unfinished = [str(p) for p, fh in self._open.items() if not fh.closed]
        if unfinished:
            raise RuntimeError(f"staged files still being written: {', '.join(unfinished)}")
        raise_waiting_stop()  # (a stop that came inside an import: nothing is committed)
        folders = sorted({p.parent for p in (*self._temps, *self._last)})
        with contextlib.ExitStack() as locks:
            for folder in folders:
                folder_for(folder / "x")
                locks.enter_context(folder_lock(folder))
                _finish_commits(folder)  # a dead run's first: it was decided before ours
            for group in (self._temps, self._last):
                for path, (_, replaces) in group.items():
                    self.check(path, replaces)
            # Files built last are built now, under the lock and before any rename:
            # nobody else changes the folder until we let go, and if building one
            # fails, nothing has been renamed yet.
            built = []
            for path, (build, _) in self._last.items():
                fd, tmp = self._folder(path).new_file(path.name)
                write_synced(fd, build(), path)
                built.append((path, tmp))
            planned = [(path, tmp) for path, (tmp, _) in self._temps.items()] + built
            with _signals_held():
                renames: dict[Path, list[tuple[Path, Path]]] = {}
                for path, tmp in planned:
                    renames.setdefault(path.parent, []).append((tmp, path))
                kept: dict[Path, dict[Path, str] | None] = {}
                moved: list[Path] = []
                try:
                    for folder, planned_here in renames.items():
                        kept[folder] = self._staging[folder].keep_replaced(planned_here)
                    # The records: from the primary's on, the commit is decided, and
                    # finished by the next command on a folder if this process dies
                    # before it is done.
                    self._write_records(renames, kept)
                    for group in (planned[: len(self._temps)], built):
                        for path, tmp in group:
                            replace_file(tmp, path)
                            moved.append(path)
                        # the results are on disk before the index that links them
                        for folder in folders:
                            sync_folder(folder)
                except OutputError:
                    self._undo(renames, kept, moved)
                    raise
                self._temps.clear()
                self._last.clear()
                self._decided.clear()  # done: nothing left to finish
        return [*self._kept, *moved]

    def _write_records(self, renames: dict[Path, list[tuple[Path, Path]]],
                       kept: dict[Path, dict[Path, str] | None], *, undo: bool = False) -> None:
        """Write each folder's commit record, the primary's (the first folder's: the
        decision) last (see :meth:`~deftransfer.output.atomic.StagingFolder.write_record`)."""
        primary, *secondaries = sorted(renames)
        for folder in secondaries if not undo else ():
            self._staging[folder].write_record(renames[folder], replaced=kept[folder],
                                               primary=self._staging[primary].path)
            self._decided.add(folder)
        self._staging[primary].write_record(
            renames[primary], replaced=kept[primary], undo=undo,
            secondaries=tuple(self._staging[f].path for f in secondaries))
        self._decided.add(primary)

    def _undo(self, renames: dict[Path, list[tuple[Path, Path]]],
              kept: dict[Path, dict[Path, str] | None], moved: list[Path]) -> None:
        """After a failed rename: put every folder back as it was before the commit (the
        renames ``moved`` are done; the files they replaced were kept: ``kept``). The
        undoing is decided first, in the primary's record, so a process that dies
        during it leaves it to the next command. If a folder kept no copies (no hard
        links there), nothing is undone: the records stay, and the next command on the
        folders finishes the commit instead."""
        if not moved:
            self._decided.clear()  # nothing renamed: the staging folders go
            return
        if any(kept.get(folder) is None for folder in renames):
            return
        try:
            self._write_records(renames, kept, undo=True)
            for folder in sorted(renames, reverse=True):  # the primary's last
                staging = self._staging[folder].path
                _apply(folder, staging, read_record(staging), undo=True)
        except OutputError:
            return  # the records stay: the next command on the folders undoes the rest
        self._decided.clear()


def _holds(path: Path, data: bytes) -> bool:
    """True if the file at ``path`` holds exactly ``data``."""
    try:
        return path.stat().st_size == len(data) and path.read_bytes() == data
    except OSError:
        return False


def finish_interrupted_commits(folder: str | os.PathLike) -> list[Path]:
    """Finish the commits that died in ``folder`` (their records list renames not done);
    returns the files put in place. Every command calls it before it reads or writes
    its output folder.

    It looks first without the folder lock, so a folder with nothing to finish is only
    read (``view`` of a read-only folder works); otherwise it takes the lock.

    Raises
    ------
    OutputError
        A rename failed (see :func:`~deftransfer.output.filesystem.replace_file`).
    """
    if not any(commit_record(staging) is not None for staging in staging_folders(folder)):
        return []
    with folder_lock(folder):
        return _finish_commits(Path(folder))


def _finish_commits(folder: Path) -> list[Path]:
    """:func:`finish_interrupted_commits`, for a caller that holds the folder lock."""
    done = []
    for staging in staging_folders(folder):
        record = read_record(staging)
        if record is None:
            continue
        with taken_over(staging) as dead:
            if not dead:
                continue  # its owner runs (it let go of the folder lock after failing)
            decision = record if record["primary"] is None else read_record(record["primary"])
            if decision is not None:  # (else its primary never decided: a failed run's)
                done += _apply(folder, staging, record, undo=decision["undo"])
                for other in record["secondaries"]:  # the commit's other folders
                    with folder_lock(other.parent), taken_over(other) as gone:
                        secondary = read_record(other)
                        if gone and secondary is not None:
                            done += _apply(other.parent, other, secondary,
                                           undo=decision["undo"])
                            shutil.rmtree(other, ignore_errors=True)
        shutil.rmtree(staging, ignore_errors=True)
    return done


def _apply(folder: Path, staging: Path, record: dict, *, undo: bool) -> list[Path]:
    """Do what the commit ``record`` of ``staging`` lists and is not done yet: its renames
    in order (the index after what it links); or, with ``undo``, put back newest first
    what those done replaced (the copies ``record["replaced"]`` names) and remove the
    files they added. Returns the files put in place."""
    done = []
    with _signals_held():
        for tmp_name, name in reversed(record["renames"]) if undo else record["renames"]:
            if os.path.lexists(staging / tmp_name):  # not renamed yet
                if not undo:
                    replace_file(staging / tmp_name, folder / name)
                    sync_folder(folder)
                    done.append(folder / name)
                continue
            if not undo:
                continue
            copy = (record["replaced"] or {}).get(name)
            if copy is None:  # a file the commit added
                try:
                    filesystem.FILES.unlink(folder / name)
                except FileNotFoundError:
                    pass
                except OSError as err:
                    raise write_error(folder / name, err) from err
            elif os.path.lexists(staging / copy):  # not put back yet
                replace_file(staging / copy, folder / name)
                done.append(folder / name)
        sync_folder(folder)
    return done


def refuse_early(stage: Staging, checks: Iterable[tuple[Path, Replaces | None]]) -> None:
    """Refuse outputs that may not be written before the long computation, not after."""
    for path, replaces in checks:
        stage.check(path, replaces)

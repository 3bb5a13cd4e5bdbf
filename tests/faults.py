"""File systems that fail on purpose, put in place of the library's seam
(:data:`deftransfer.output.filesystem.FILES`) by the tests of write errors
(test_output_filesystem, and the demo's, the batch's and the add-on engines' in their
files), and what those tests share: the seam swapped in, a folder's whole state, the
one-line write error."""

from __future__ import annotations

import collections
import contextlib
import errno
import os
from pathlib import Path

from deftransfer.output import filesystem

#: The calls of the seam that write (or rename) and can fail.
OPERATIONS = ("open", "write", "fsync", "close", "mkdir", "link", "replace", "rename")

#: Causes a write may fail with, and what the one-line error then says to do.
CAUSES = {
    errno.ENOSPC: "free some space or choose another output folder",
    errno.EDQUOT: "free some space or choose another output folder",
    errno.EIO: "the disk reported an error: check it, or choose another output folder",
    errno.EROFS: "the file system is read-only: choose another output folder",
    errno.EACCES: "check the folder's permissions or choose another output folder",
}
#: The causes, taken in turn.
ERRNOS = tuple(CAUSES)


class Counting(filesystem.FileSystem):
    """Counts the calls of each operation."""

    def __init__(self) -> None:
        self.calls: collections.Counter = collections.Counter()

    def __getattribute__(self, name: str):
        if name in OPERATIONS:
            object.__getattribute__(self, "calls")[name] += 1
        return object.__getattribute__(self, name)


#: The operations on a path: once one fails, a call again on the same path fails too (a
#: read-only or full file system stays so when the call is tried again).
_ON_PATHS = ("open", "mkdir", "link", "replace", "rename")


class Failing(filesystem.FileSystem):
    """Fails the ``n``-th call of ``operation`` with ``OSError(cause)``, and every later
    one on the same path (the file is left as a real failure would: a failed close
    still closes the descriptor)."""

    def __init__(self, operation: str, n: int, cause: int) -> None:
        self.operation, self.n, self.cause, self.count, self.failed = operation, n, cause, 0, False
        self.refused: set[str] = set()

    def __getattribute__(self, name: str):
        method = object.__getattribute__(self, name)
        if name != object.__getattribute__(self, "operation"):
            return method

        def call(*args, **kwargs):
            self.count += 1
            where = os.fspath(args[0]) if name in _ON_PATHS else None
            if self.count == self.n or where in self.refused:
                self.failed = True
                if where is not None:
                    self.refused.add(where)
                if name == "close":
                    os.close(args[0])
                error = PermissionError if self.cause == errno.EACCES else OSError
                raise error(self.cause, os.strerror(self.cause))
            return method(*args, **kwargs)

        return call


@contextlib.contextmanager
def seam(monkeypatch, files: filesystem.FileSystem):
    """Put ``files`` in place of the seam for the block (then a plain one again)."""
    monkeypatch.setattr(filesystem, "FILES", files)
    try:
        yield files
    finally:
        monkeypatch.setattr(filesystem, "FILES", filesystem.FileSystem())


def folder_state(folder: Path) -> dict[str, bytes]:
    """Every file and folder under ``folder`` (hidden ones included) -> its bytes (None
    for a folder)."""
    if not folder.exists():
        return {}
    return {p.relative_to(folder).as_posix(): p.read_bytes() if p.is_file() else None
            for p in sorted(folder.rglob("*"))}


def assert_write_error(code: int, stdout: str, stderr: str, cause: int, out: Path) -> None:
    """Exit 2 and one line naming a file of ``out`` (or ``out``), the cause and its fix."""
    assert code == 2, stderr
    assert stdout == "" and stderr.count("\n") == 1 and "Traceback" not in stderr, stderr
    line = stderr.rstrip("\n")
    assert line.startswith(f"deftransfer: error: {out}"), line
    assert f"({os.strerror(cause)})" in line, line
    if "cannot be replaced" not in line:  # (a held file's own message: tried again first)
        fix = CAUSES[cause]
        if "cannot write to this folder" in line:
            fix = fix.replace("another output folder", "another one")
        assert line.endswith(f"; {fix} with --out"), line

"""File systems that fail on purpose, put in place of the library's seam
(:data:`deftransfer.output.filesystem.FILES`) by the tests of write errors."""

from __future__ import annotations

import collections
import errno
import os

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

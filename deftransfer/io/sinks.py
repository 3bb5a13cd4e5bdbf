"""Streaming writers: a result format's files written a chunk of poses at a time.

Every result format has an *opener* (``open_sink(new_file, header)``, see
:class:`Sink`): it is given the poses' :class:`~deftransfer.mesh.PoseHeader` (the
mesh, every name, the frame rate: all but the positions) and a ``new_file(name)``
that creates a file to write into (in the pipeline, a staged file of
:meth:`deftransfer.output.commit.Staging.open`), and returns a sink that takes the poses
a chunk at a time. Memory then stays flat in the number of poses: a point cache
appends its frames, OBJ writes a file per pose, npz streams its ``poses`` member,
glb streams its binary chunk to a scratch file and writes its JSON at the end.

:func:`written_files` runs an opener on poses held in memory, for the whole-file
writers (``Format.write``): the same bytes, whatever the chunk size.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable, Iterator
from typing import BinaryIO, Protocol

import numpy as np

from ..mesh import PoseHeader, PoseSet

#: ``new_file(name)``: a new file, open for binary writing, for the result called ``name``.
NewFile = Callable[[str], BinaryIO]

#: Poses given to a sink at a time by :func:`written_files`.
MEMORY_CHUNK = 64


class Sink(Protocol):
    """A result being written: ``write`` the poses in order, a chunk at a time, then
    ``close``."""

    def write(self, V: np.ndarray, names: tuple[str, ...], comments: tuple[str, ...]) -> None:
        """Add poses ``V`` (k, n, 3) float64, the next ``k`` of the header's, with their
        ``names`` and ``comments`` (empty strings where there are none)."""

    def close(self) -> list[tuple[str, int]]:
        """Finish and close every file; returns their names and sizes in bytes.

        Raises
        ------
        ValueError
            Fewer (or more) poses were written than the header has.
        """

    def abort(self) -> None:
        """Close every file unfinished (the run failed: its staged files are removed)."""


def aborted(fh: BinaryIO) -> None:
    """Close ``fh`` after a failure, whatever state it is in."""
    discard = getattr(fh, "discard", None)
    with contextlib.suppress(OSError, ValueError):
        discard() if discard is not None else fh.close()


#: ``open_sink(new_file, header)``: the sink of a format, writing into ``new_file`` files.
Opener = Callable[[NewFile, PoseHeader], Sink]


class Counter:
    """How many poses a sink has been given, checked against the header's count."""

    def __init__(self, header: PoseHeader) -> None:
        self.expected, self.done = len(header.names), 0

    def add(self, V: np.ndarray) -> int:
        """Count the chunk ``V``; returns the index of its first pose."""
        start = self.done
        self.done += len(V)
        if self.done > self.expected:
            raise ValueError(f"{self.done} poses written, the header has {self.expected}")
        return start

    def check(self) -> None:
        if self.done != self.expected:
            raise ValueError(f"{self.done} poses written, the header has {self.expected}")


def file_size(fh: BinaryIO) -> int:
    """The size of the file ``fh`` once written (its end position)."""
    return fh.seek(0, io.SEEK_END)


class _Kept(io.BytesIO):
    """A file in memory that keeps its bytes once closed."""

    value = b""

    def close(self) -> None:
        if not self.closed:
            self.value = self.getvalue()
        super().close()


def written_files(open_sink: Opener, poses: PoseSet,
                  chunk: int = MEMORY_CHUNK) -> Iterator[tuple[str, bytes]]:
    """The files (name, bytes) that ``open_sink``'s sink writes for ``poses``, given
    ``chunk`` poses at a time (the bytes do not depend on it)."""
    files: dict[str, _Kept] = {}

    def new_file(name: str) -> BinaryIO:
        files[name] = _Kept()
        return files[name]

    sink = open_sink(new_file, poses.header)
    comments = poses.comments or ("",) * len(poses.names)
    for i in range(0, len(poses.names), chunk):
        sink.write(np.asarray(poses.V_poses[i : i + chunk]),
                   tuple(poses.names[i : i + chunk]), tuple(comments[i : i + chunk]))
    for name, _ in sink.close():
        yield name, files[name].value

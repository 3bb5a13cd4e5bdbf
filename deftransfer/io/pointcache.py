"""Point caches: PC2 and MDD, the vertex positions of every frame of a sequence.

Both hold one (n, 3) float32 block per frame in the mesh's vertex order and no
connectivity: Blender's Mesh Cache modifier plays either on the target mesh
(frame 1 = the first pose, with the modifier's Frame Start at 1), and the MDD
importer add-on loads MDD as shape keys.

* PC2 (little-endian): ``"POINTCACHE2\\0"``, version 1, vertex count, start frame,
  sample rate (frames per sample), sample count, then the samples.
* MDD (big-endian): frame count, vertex count, the time of every frame in
  seconds, then the frames.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

import numpy as np

from ..errors import PoseError
from ..mesh import DEFAULT_FPS, Mesh, PoseHeader, PoseSet
from .frames import FileFrames
from .input_files import open_input
from .sinks import Counter, NewFile, Sink, aborted, file_size, written_files

_PC2_MAGIC = b"POINTCACHE2\0"
_PC2_HEADER = struct.Struct("<12siiffi")


class _CacheSink:
    """A point cache written as it comes: the header (the frame count is known), then
    every frame appended in the cache's byte order."""

    def __init__(self, fh: BinaryIO, name: str, header: PoseHeader, head: bytes,
                 dtype: str) -> None:
        self.fh, self.name, self.dtype = fh, name, dtype
        self.count = Counter(header)
        fh.write(head)

    def write(self, V: np.ndarray, names: tuple[str, ...], comments: tuple[str, ...]) -> None:
        self.count.add(V)
        self.fh.write(np.ascontiguousarray(V, self.dtype).tobytes())

    def close(self) -> list[tuple[str, int]]:
        self.count.check()
        size = file_size(self.fh)
        self.fh.close()
        return [(self.name, size)]

    def abort(self) -> None:
        aborted(self.fh)


def pc2_sink(new_file: NewFile, header: PoseHeader) -> Sink:
    """The streaming writer of ``<name>.pc2`` (:mod:`deftransfer.io.sinks`): sample k at
    frame k + 1."""
    name = f"{header.name}.pc2"
    head = _PC2_HEADER.pack(_PC2_MAGIC, 1, len(header.mesh.V), 1.0, 1.0, len(header.names))
    return _CacheSink(new_file(name), name, header, head, "<f4")


def mdd_sink(new_file: NewFile, header: PoseHeader) -> Sink:
    """The streaming writer of ``<name>.mdd``: frame k at time k / fps seconds."""
    name = f"{header.name}.mdd"
    P = len(header.names)
    times = np.arange(P) / (header.fps or DEFAULT_FPS)
    head = struct.pack(">ii", P, len(header.mesh.V)) + times.astype(">f4").tobytes()
    return _CacheSink(new_file(name), name, header, head, ">f4")


def pc2_bytes(poses: PoseSet) -> bytes:
    """The ``.pc2`` file of ``poses``: sample k at frame k + 1."""
    return dict(written_files(pc2_sink, poses))[f"{poses.name}.pc2"]


def mdd_bytes(poses: PoseSet) -> bytes:
    """The ``.mdd`` file of ``poses``: frame k at time k / fps seconds."""
    return dict(written_files(mdd_sink, poses))[f"{poses.name}.mdd"]


def _frames(path: Path, size: int, offset: int, P: int, n: int, dtype: str,
            reference: Mesh) -> tuple[list[str], FileFrames]:
    where = f" ({reference.path.name})" if reference.path else ""
    if n != len(reference.V):
        raise PoseError(f"{path}: has {n} vertices, the source reference{where} has "
                        f"{len(reference.V)}; a point cache must be of the reference mesh")
    if P < 1 or size != offset + P * n * 12:
        raise PoseError(f"{path}: {size} bytes, but its header says {P} frames of {n} "
                        "vertices; the file is truncated or damaged: export it again")
    V = FileFrames(path, offset=offset, count=P, n=n, dtype=dtype)
    if not V.all_finite():
        raise PoseError(f"{path}: has coordinates that are not finite numbers")
    return [f"{path.stem}-{k + 1:04d}" for k in range(P)], V


def _head(path: Path, what: str, size: int) -> tuple[bytes, int]:
    """The first ``size`` bytes of a point cache and the file's size (no size limit: the
    frames are read a chunk at a time)."""
    with open_input(path, PoseError, what, limited=False) as fh:
        try:
            return fh.read(size), os.fstat(fh.fileno()).st_size
        except OSError as err:
            raise PoseError(f"{path}: cannot read ({err.strerror or err})") from err


def pc2_poses(path: Path, reference: Mesh) -> tuple[list[str], FileFrames]:
    """The samples of a ``.pc2`` file as poses ``<stem>-0001``, ... of ``reference``
    (read lazily: :class:`~deftransfer.io.frames.FileFrames`, checked to be finite).

    Raises
    ------
    PoseError
        Not a PC2 file, truncated, or for a mesh with another vertex count.
    """
    path = Path(path)
    data, size = _head(path, "PC2", _PC2_HEADER.size)
    if len(data) < _PC2_HEADER.size or data[:12] != _PC2_MAGIC:
        raise PoseError(f"{path}: not a PC2 point cache (no POINTCACHE2 header)")
    _, _, n, _, _, P = _PC2_HEADER.unpack_from(data)
    return _frames(path, size, _PC2_HEADER.size, P, n, "<f4", reference)


def mdd_poses(path: Path, reference: Mesh) -> tuple[list[str], FileFrames]:
    """The frames of an ``.mdd`` file as poses ``<stem>-0001``, ... of ``reference``
    (read lazily, as :func:`pc2_poses`).

    Raises
    ------
    PoseError
        Truncated, or for a mesh with another vertex count.
    """
    path = Path(path)
    data, size = _head(path, "MDD", 8)
    if len(data) < 8:
        raise PoseError(f"{path}: not an MDD point cache (too short for its header)")
    P, n = struct.unpack_from(">ii", data)
    if P < 1 or n < 1 or P > size:
        raise PoseError(f"{path}: not an MDD point cache (its header says {P} frames of "
                        f"{n} vertices)")
    return _frames(path, size, 8 + 4 * P, P, n, ">f4", reference)


def pc2_files(poses: PoseSet) -> Iterator[tuple[str, bytes]]:
    """``<name>.pc2``: the writer of the ``pc2`` format (see :func:`pc2_bytes`)."""
    return written_files(pc2_sink, poses)


def mdd_files(poses: PoseSet) -> Iterator[tuple[str, bytes]]:
    """``<name>.mdd``: the writer of the ``mdd`` format (see :func:`mdd_bytes`)."""
    return written_files(mdd_sink, poses)

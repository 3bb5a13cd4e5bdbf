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

import struct
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..errors import PoseError
from ..mesh import DEFAULT_FPS, Mesh, PoseSet
from .files import read_bytes

_PC2_MAGIC = b"POINTCACHE2\0"
_PC2_HEADER = struct.Struct("<12siiffi")


def pc2_bytes(poses: PoseSet) -> bytes:
    """The ``.pc2`` file of ``poses``: sample k at frame k + 1."""
    P, n = poses.V_poses.shape[:2]
    return (_PC2_HEADER.pack(_PC2_MAGIC, 1, n, 1.0, 1.0, P)
            + np.ascontiguousarray(poses.V_poses, "<f4").tobytes())


def mdd_bytes(poses: PoseSet) -> bytes:
    """The ``.mdd`` file of ``poses``: frame k at time k / fps seconds."""
    P, n = poses.V_poses.shape[:2]
    times = np.arange(P) / (poses.fps or DEFAULT_FPS)
    return (struct.pack(">ii", P, n) + times.astype(">f4").tobytes()
            + np.ascontiguousarray(poses.V_poses, ">f4").tobytes())


def _frames(path: Path, data: bytes, offset: int, P: int, n: int, dtype: str,
            reference: Mesh) -> tuple[list[str], np.ndarray]:
    where = f" ({reference.path.name})" if reference.path else ""
    if n != len(reference.V):
        raise PoseError(f"{path}: has {n} vertices, the source reference{where} has "
                        f"{len(reference.V)}; a point cache must be of the reference mesh")
    if P < 1 or len(data) != offset + P * n * 12:
        raise PoseError(f"{path}: {len(data)} bytes, but its header says {P} frames of {n} "
                        "vertices; the file is truncated or damaged: export it again")
    V = np.frombuffer(data, dtype, count=P * n * 3, offset=offset).reshape(P, n, 3)
    if not np.isfinite(V).all():
        raise PoseError(f"{path}: has coordinates that are not finite numbers")
    return [f"{path.stem}-{k + 1:04d}" for k in range(P)], V.astype(np.float64)


def pc2_poses(path: Path, reference: Mesh) -> tuple[list[str], np.ndarray]:
    """The samples of a ``.pc2`` file as poses ``<stem>-0001``, ... of ``reference``.

    Raises
    ------
    PoseError
        Not a PC2 file, truncated, or for a mesh with another vertex count.
    """
    path = Path(path)
    data = read_bytes(path, PoseError, "PC2")
    if len(data) < _PC2_HEADER.size or data[:12] != _PC2_MAGIC:
        raise PoseError(f"{path}: not a PC2 point cache (no POINTCACHE2 header)")
    _, _, n, _, _, P = _PC2_HEADER.unpack_from(data)
    return _frames(path, data, _PC2_HEADER.size, P, n, "<f4", reference)


def mdd_poses(path: Path, reference: Mesh) -> tuple[list[str], np.ndarray]:
    """The frames of an ``.mdd`` file as poses ``<stem>-0001``, ... of ``reference``.

    Raises
    ------
    PoseError
        Truncated, or for a mesh with another vertex count.
    """
    path = Path(path)
    data = read_bytes(path, PoseError, "MDD")
    if len(data) < 8:
        raise PoseError(f"{path}: not an MDD point cache (too short for its header)")
    P, n = struct.unpack_from(">ii", data)
    if P < 1 or n < 1 or P > len(data):
        raise PoseError(f"{path}: not an MDD point cache (its header says {P} frames of "
                        f"{n} vertices)")
    return _frames(path, data, 8 + 4 * P, P, n, ">f4", reference)


def pc2_files(poses: PoseSet) -> Iterator[tuple[str, bytes]]:
    """``<name>.pc2``: the writer of the ``pc2`` format (see :func:`pc2_bytes`)."""
    yield f"{poses.name}.pc2", pc2_bytes(poses)


def mdd_files(poses: PoseSet) -> Iterator[tuple[str, bytes]]:
    """``<name>.mdd``: the writer of the ``mdd`` format (see :func:`mdd_bytes`)."""
    yield f"{poses.name}.mdd", mdd_bytes(poses)

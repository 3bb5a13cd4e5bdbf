"""NumPy ``.npz`` archives, written byte-identically for equal inputs; the poses format."""

from __future__ import annotations

import io
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..errors import PoseError
from ..mesh import Mesh, PoseSet
from .files import read_bytes


def npz_bytes(**arrays: np.ndarray) -> bytes:
    """An ``.npz`` archive (readable by ``np.load``) that is byte-identical for equal inputs.

    ``np.savez`` stamps every member with the current time; this writes fixed stamps.
    """
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name, value in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
            zf.writestr(info, member.getvalue())
    return buf.getvalue()



def npz_pose_bytes(poses: PoseSet) -> bytes:
    """The ``.npz`` of ``poses``: ``poses`` (P, n, 3) float64, ``names`` (P,), ``F``, ``fps``.

    ``fps`` is 0 for independent shapes. Read with ``np.load(path)`` (no pickles).
    """
    return npz_bytes(poses=np.asarray(poses.V_poses, np.float64),
                     names=np.array(poses.names, dtype=str), F=poses.mesh.F,
                     fps=np.array(poses.fps or 0.0))


def npz_poses(path: Path, reference: Mesh) -> tuple[list[str], np.ndarray]:
    """The ``poses`` and ``names`` of an ``.npz`` written by :func:`npz_pose_bytes`.

    Raises
    ------
    PoseError
        Not such an archive, or poses of another vertex count.
    """
    path = Path(path)
    data = read_bytes(path, PoseError, "npz")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            V, names = z["poses"], z["names"]
    except Exception as err:  # zipfile, key and value errors alike
        raise PoseError(f"{path}: not a deftransfer poses archive ({type(err).__name__}: "
                        f"{err}); it needs 'poses' (P, n, 3) and 'names' (P,)") from err
    n = len(reference.V)
    if (V.ndim != 3 or V.shape[1:] != (n, 3) or V.dtype.kind != "f" or names.shape != (len(V),)
            or names.dtype.kind != "U" or not np.isfinite(V).all()):
        raise PoseError(f"{path}: its poses have shape {V.shape} and its names {names.shape}; "
                        f"expected (P, {n}, 3) finite numbers and P names")
    return [str(s) for s in names], V.astype(np.float64)


def npz_files(poses: PoseSet) -> Iterator[tuple[str, bytes]]:
    """``<name>.npz``: the writer of the ``npz`` format (see :func:`npz_pose_bytes`)."""
    yield f"{poses.name}.npz", npz_pose_bytes(poses)

"""NumPy ``.npz`` archives, written byte-identically for equal inputs, read within a size
limit (a zip bomb is refused before it is decompressed); the poses format."""

from __future__ import annotations

import dataclasses
import io
import math
import zipfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import BinaryIO

import numpy as np

from ..errors import PoseError
from ..mesh import Mesh, PoseSet
from .files import LIMIT_VARIABLE, input_limit, open_input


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



@dataclasses.dataclass
class NpzTooLarge(Exception):
    """An ``.npz`` member that would decompress to more than the limit (see
    :func:`npz_arrays`)."""

    name: str
    size: int
    limit: int

    def message(self, path: Path, what: str, fix: str) -> str:
        """One line: the file, the array, its size and the limit, and ``fix``."""
        return (f"{path}: its {self.name} array would take {_size(self.size)} once "
                f"decompressed, more than the {_size(self.limit)} deftransfer reads from "
                f"{what} file; {fix} (if it is right, set {LIMIT_VARIABLE} to a larger size "
                "in MiB)")


def _size(n: int) -> str:
    return f"{n / (1 << 30):.1f} GiB" if n >= 1 << 30 else f"{n / (1 << 20):.1f} MiB"


#: Bytes read at a time into an array (numpy's own reader reads this much too).
_CHUNK = 1 << 24


def npz_arrays(fh: BinaryIO, names: Sequence[str], *, limit: int) -> dict[str, np.ndarray]:
    """The arrays ``names`` of the ``.npz`` archive open in ``fh``, decompressing at most
    ``limit`` bytes in all.

    Each member's decompressed size, as its zip entry declares it and as its ``.npy``
    header implies it (shape x item size), is checked against what is left of ``limit``
    before anything is allocated; the zip reader stops at the declared size, so a
    member that inflates past it is truncated (and fails its checksum), never larger.

    Raises
    ------
    NpzTooLarge
        A member past the limit.
    KeyError, ValueError, zipfile.BadZipFile, EOFError
        A missing array, a malformed or object (pickle) array, a damaged archive.
    """
    out = {}
    left = limit
    with zipfile.ZipFile(fh) as zf:
        for name in names:
            info = zf.getinfo(f"{name}.npy")
            if info.file_size > left:
                raise NpzTooLarge(name, info.file_size, limit)
            with zf.open(info) as member:
                version = np.lib.format.read_magic(member)
                if version not in ((1, 0), (2, 0), (3, 0)):
                    raise ValueError(f"{name}: .npy format version {version}")
                header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                          else np.lib.format.read_array_header_2_0)
                shape, fortran, dtype = header(member)
                if dtype.hasobject:
                    raise ValueError(f"{name}: an array of Python objects (a pickle)")
                count = math.prod(shape)
                nbytes = count * dtype.itemsize
                if nbytes > left:
                    raise NpzTooLarge(name, nbytes, limit)
                if nbytes > info.file_size:
                    raise ValueError(f"{name}: its header says {nbytes} bytes, its zip entry "
                                     f"holds {info.file_size}")
                array = np.empty(count, dtype)
                view = memoryview(array.reshape(-1).view(np.uint8)) if nbytes else None
                done = 0
                while done < nbytes:
                    chunk = member.read(min(_CHUNK, nbytes - done))
                    if not chunk:
                        raise EOFError(f"{name}: the array ends early")
                    view[done : done + len(chunk)] = chunk
                    done += len(chunk)
                left -= max(nbytes, 0)
            out[name] = array.reshape(shape, order="F" if fortran else "C")
    return out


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
    try:
        with open_input(path, PoseError, "npz") as fh:
            arrays = npz_arrays(fh, ("poses", "names"), limit=input_limit("npz"))
        V, names = arrays["poses"], arrays["names"]
    except NpzTooLarge as big:
        raise PoseError(big.message(path, "an npz poses",
                                    "the file is damaged or not a poses archive")) from None
    except PoseError:
        raise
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

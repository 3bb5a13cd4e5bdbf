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
from ..mesh import Mesh, PoseHeader, PoseSet
from .frames import ArrayFrames, FileFrames, Frames, ZipMemberFrames
from .input_files import LIMIT_VARIABLE, input_limit, open_input
from .sinks import Counter, NewFile, Sink, aborted, file_size, written_files


def npz_bytes(**arrays: np.ndarray) -> bytes:
    """An ``.npz`` archive (readable by ``np.load``) that is byte-identical for equal inputs.

    ``np.savez`` stamps every member with the current time; this writes fixed stamps.
    """
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        _add_arrays(zf, arrays)
    return buf.getvalue()


def _member(name: str) -> zipfile.ZipInfo:
    return zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))


def _add_arrays(zf: zipfile.ZipFile, arrays: dict[str, np.ndarray]) -> None:
    """Add ``arrays`` to ``zf`` as ``<name>.npy`` members with fixed stamps."""
    for name, value in arrays.items():
        member = io.BytesIO()
        np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
        zf.writestr(_member(name), member.getvalue())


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


def npz_arrays(fh: BinaryIO, names: Sequence[str], *, limit: int,
               optional: Sequence[str] = ()) -> dict[str, np.ndarray]:
    """The arrays ``names`` of the ``.npz`` archive open in ``fh``, and those of
    ``optional`` that it has, decompressing at most ``limit`` bytes in all.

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
        present = {n for n in optional if f"{n}.npy" in zf.namelist()}
        for name in [*names, *(n for n in optional if n in present)]:
            info = _member_info(zf, name, left, limit)
            with zf.open(info) as member:
                shape, fortran, dtype, nbytes = _member_header(member, name, left, limit,
                                                               info.file_size)
                array = np.empty(math.prod(shape), dtype)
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


def _member_info(zf: zipfile.ZipFile, name: str, left: int, limit: int) -> zipfile.ZipInfo:
    """The zip entry of array ``name``, refused if it declares more than ``left`` bytes."""
    info = zf.getinfo(f"{name}.npy")
    if info.file_size > left:
        raise NpzTooLarge(name, info.file_size, limit)
    return info


def _member_header(member: BinaryIO, name: str, left: int, limit: int,
                   size: int) -> tuple[tuple[int, ...], bool, np.dtype, int]:
    """The shape, order, dtype and size in bytes of the ``.npy`` member open in ``member``
    (read up to its data), checked against the ``left`` bytes of ``limit`` and the
    member's own ``size``."""
    version = np.lib.format.read_magic(member)
    if version not in ((1, 0), (2, 0), (3, 0)):
        raise ValueError(f"{name}: .npy format version {version}")
    header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
              else np.lib.format.read_array_header_2_0)
    shape, fortran, dtype = header(member)
    if dtype.hasobject:
        raise ValueError(f"{name}: an array of Python objects (a pickle)")
    nbytes = math.prod(shape) * dtype.itemsize
    if nbytes > left:
        raise NpzTooLarge(name, nbytes, limit)
    if nbytes > size:
        raise ValueError(f"{name}: its header says {nbytes} bytes, its zip entry "
                         f"holds {size}")
    return shape, fortran, dtype, nbytes


class _NpzSink:
    """The npz of poses written as they come: the ``poses`` member first, its size known
    from the header, streamed into the (uncompressed) archive; the small arrays after it."""

    def __init__(self, fh: BinaryIO, name: str, header: PoseHeader) -> None:
        self.fh, self.name, self.header = fh, name, header
        self.count = Counter(header)
        shape = (len(header.names), len(header.mesh.V), 3)
        head = io.BytesIO()  # what np.lib.format.write_array writes before the data
        np.lib.format.write_array_header_1_0(head, {
            "descr": np.lib.format.dtype_to_descr(np.dtype(np.float64)),
            "fortran_order": False, "shape": shape})
        info = _member("poses")
        info.file_size = len(head.getvalue()) + math.prod(shape) * 8  # as writestr sets it
        self.zf = zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_STORED)
        try:
            self.member = self.zf.open(info, "w")
            self.member.write(head.getvalue())
        except BaseException:
            self.zf.fp = None  # unfinished: its clean-up would write to the failed file
            raise

    def write(self, V: np.ndarray, names: tuple[str, ...], comments: tuple[str, ...]) -> None:
        self.count.add(V)
        self.member.write(np.ascontiguousarray(V, np.float64).tobytes())

    def close(self) -> list[tuple[str, int]]:
        self.count.check()
        self.member.close()
        _add_arrays(self.zf, _pose_arrays(self.header))
        self.zf.close()
        size = file_size(self.fh)
        self.fh.close()
        return [(self.name, size)]

    def abort(self) -> None:
        # The file is removed with the staging folder: close it, then let the archive go
        # unfinished (its own clean-up would write to the closed file when collected).
        aborted(self.fh)
        io.BufferedIOBase.close(self.member)
        self.zf.fp = None


def _pose_arrays(header: PoseHeader) -> dict[str, np.ndarray]:
    """The arrays of a poses archive after ``poses``."""
    return {"names": np.array(header.names, dtype=str), "F": header.mesh.F,
            "fps": np.array(header.fps or 0.0)}


def npz_sink(new_file: NewFile, header: PoseHeader) -> Sink:
    """The streaming writer of ``<name>.npz`` (:mod:`deftransfer.io.sinks`; the bytes of
    :func:`npz_pose_bytes`)."""
    name = f"{header.name}.npz"
    return _NpzSink(new_file(name), name, header)


def npz_pose_bytes(poses: PoseSet) -> bytes:
    """The ``.npz`` of ``poses``: ``poses`` (P, n, 3) float64, ``names`` (P,), ``F``, ``fps``.

    ``fps`` is 0 for independent shapes. Read with ``np.load(path)`` (no pickles).
    """
    return npz_bytes(poses=np.asarray(poses.V_poses, np.float64), **_pose_arrays(poses.header))


def _poses_member(fh: BinaryIO, path: Path, n: int, limit: int) -> Frames:
    """The ``poses`` member of the archive open in ``fh`` as lazy frames, after one pass
    over it (a chunk at a time) that checks its zip checksum and that every value is
    finite. A stored member is then read by offset, a compressed one as a stream."""
    with zipfile.ZipFile(fh) as zf:
        info = _member_info(zf, "poses", limit, limit)
        with zf.open(info) as member:
            shape, fortran, dtype, nbytes = _member_header(member, "poses", limit, limit,
                                                           info.file_size)
            at = member.tell()
            if len(shape) != 3 or tuple(shape[1:]) != (n, 3) or dtype.kind != "f":
                raise _BadPoses(shape)
            if fortran:  # no real writer makes these: read it whole
                member.seek(0)
                return ArrayFrames(npz_arrays(fh, ("poses",), limit=limit)["poses"])
            done, finite = 0, True
            while done < nbytes:
                chunk = member.read(min(_CHUNK, nbytes - done))
                if not chunk:
                    raise EOFError("poses: the array ends early")
                finite = finite and bool(np.isfinite(np.frombuffer(chunk, dtype)).all())
                done += len(chunk)
            member.read()  # to its end: the zip reader checks the checksum there
            if not finite:
                raise _BadPoses(shape)
        if info.compress_type != zipfile.ZIP_STORED:
            return ZipMemberFrames(path, info.filename, data_offset=at, count=shape[0], n=n,
                                   dtype=dtype.str)
        fh.seek(info.header_offset)
        local = fh.read(30)  # the member's local header: its name and extra field follow
        start = info.header_offset + 30 + int.from_bytes(local[26:28], "little") + (
            int.from_bytes(local[28:30], "little"))
        return FileFrames(path, offset=start + at, count=shape[0], n=n, dtype=dtype.str)


class _BadPoses(Exception):
    """A poses member of the wrong shape, kind, or with values that are not finite."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        self.shape = tuple(shape)


def npz_poses(path: Path, reference: Mesh) -> tuple[list[str], Frames]:
    """The ``poses`` and ``names`` of an ``.npz`` written by :func:`npz_pose_bytes`, the
    poses read lazily (:mod:`deftransfer.io.frames`; they are checked in one pass).

    Raises
    ------
    PoseError
        Not such an archive, or poses of another vertex count.
    """
    path = Path(path)
    n = len(reference.V)
    limit = input_limit("npz")
    bad = None
    try:
        with open_input(path, PoseError, "npz") as fh:
            try:
                V = _poses_member(fh, path, n, limit)
            except _BadPoses as err:
                V, bad = None, err.shape
            fh.seek(0)
            left = limit - (0 if V is None else V.shape[0] * n * 24)
            names = npz_arrays(fh, ("names",), limit=left)["names"]
    except NpzTooLarge as big:
        big.limit = limit
        raise PoseError(big.message(path, "an npz poses",
                                    "the file is damaged or not a poses archive")) from None
    except PoseError:
        raise
    except Exception as err:  # zipfile, key and value errors alike
        raise PoseError(f"{path}: not a deftransfer poses archive ({type(err).__name__}: "
                        f"{err}); it needs 'poses' (P, n, 3) and 'names' (P,)") from err
    shape = bad if V is None else V.shape
    if V is None or names.shape != (shape[0],) or names.dtype.kind != "U":
        raise PoseError(f"{path}: its poses have shape {shape} and its names {names.shape}; "
                        f"expected (P, {n}, 3) finite numbers and P names")
    return [str(s) for s in names], V


def npz_files(poses: PoseSet) -> Iterator[tuple[str, bytes]]:
    """``<name>.npz``: the writer of the ``npz`` format (see :func:`npz_pose_bytes`)."""
    return written_files(npz_sink, poses)

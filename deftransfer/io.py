"""Files in and out: OBJ meshes, marker lists, configs, atomic writes.

Only this module parses files. Everything it returns is plain numpy arrays or
small frozen dataclasses; every problem is raised as a :mod:`deftransfer.errors`
kind whose message names the file and the entry.

The OBJ reader is vectorised (numpy over the file's lines and bytes) rather
than built on pywavefront: pywavefront parses every line in Python (0.40 s for
the camel against 0.14 s here), drops the corner-level ``v/vt/vn`` indices the
writer needs to keep a file's layout, and raises untyped exceptions on bad
input. The tests use it as an independent check of this reader.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import os
import re
import tempfile
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ConfigError, MarkerError, MeshError, OutputError, PoseError
from .validate import unique_markers

# --------------------------------------------------------------------------------------
# Atomic writes


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: Mode of written results: what ``open()`` would give (0o666 less the umask), not
#: the 0o600 of :func:`tempfile.mkstemp`, so results stay readable by others.
_FILE_MODE = 0o666 & ~_umask()


def _temp_beside(path: Path) -> tuple[int, Path]:
    """Create (open) a temporary file beside ``path``, creating its folder if needed."""
    folder = path.parent
    blocker = next((p for p in (folder, *folder.parents) if p.exists()), None)
    if blocker is not None and not blocker.is_dir():
        inside = "" if blocker == folder else f" cannot be created: {blocker}"
        raise OutputError(
            f"{folder}:{inside} is a file, not a folder; choose another output folder with --out"
        )
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}-", suffix=path.suffix + ".part",
                                   dir=folder)
    except OSError as err:
        raise OutputError(
            f"{folder}: cannot write to this folder ({err.strerror or err}); "
            "choose another one with --out"
        ) from err
    try:
        os.fchmod(fd, _FILE_MODE)
    except (OSError, AttributeError):  # pragma: no cover - Windows has no fchmod
        pass
    return fd, Path(tmp)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    On any exception the temporary file is removed and ``path`` is untouched, so a
    failure never leaves half a result and never destroys an earlier one.

    Raises
    ------
    OutputError
        If the folder cannot be created or written.
    """
    path = Path(path)
    fd, tmp_path = _temp_beside(path)
    os.close(fd)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except OSError as err:
        tmp_path.unlink(missing_ok=True)
        raise OutputError(f"{path}: cannot write ({err.strerror or err})") from err
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8", newline="")


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


class Staging:
    """Write several result files all-or-nothing.

    ``add`` writes each file under a temporary name beside its destination;
    ``commit`` renames them all into place. Leaving the ``with`` block without
    committing (an error anywhere) removes the temporary files, so no result is
    left half-written and earlier results in the folder stay as they were.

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

    def __init__(self) -> None:
        self._temps: dict[Path, Path] = {}
        self._writers: dict[Path, Any] = {}
        self._made: list[Path] = []  # folders this staging created, deepest last

    def __enter__(self) -> Staging:
        return self

    def __exit__(self, *exc: object) -> None:
        for tmp in self._temps.values():
            tmp.unlink(missing_ok=True)
        self._temps.clear()
        if exc[0] is not None:  # failed: remove the folders made for nothing
            for folder in reversed(self._made):
                with contextlib.suppress(OSError):
                    folder.rmdir()

    def has(self, path: str | os.PathLike) -> bool:
        return Path(path) in self._temps or Path(path) in self._writers

    def add(self, path: str | os.PathLike, data: bytes | None, writer: Any = None) -> None:
        """Stage ``data`` for ``path``; or, with ``writer``, call ``writer(folder)`` on commit."""
        path = Path(path)
        if writer is not None:
            self._writers[path] = writer
            return
        missing = [p for p in (path.parent, *path.parent.parents) if not p.exists()]
        fd, tmp = _temp_beside(path)
        self._made += [p for p in reversed(missing) if p not in self._made]
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
        except OSError as err:
            tmp.unlink(missing_ok=True)
            raise OutputError(f"{path}: cannot write ({err.strerror or err})") from err
        old = self._temps.pop(path, None)
        if old is not None:
            old.unlink(missing_ok=True)
        self._temps[path] = tmp

    def commit(self) -> list[Path]:
        """Rename every staged file into place; returns the destinations."""
        done = []
        try:
            # Writers first (shared assets such as plotly.min.js): if one fails, no
            # result has been renamed into place yet.
            for path, writer in self._writers.items():
                writer(path.parent)
                done.append(path)
            for path, tmp in list(self._temps.items()):
                os.replace(tmp, path)
                del self._temps[path]
                done.append(path)
        except OSError as err:
            raise OutputError(f"cannot write results ({err.strerror or err})") from err
        return done


def _read_bytes(path: Path, error: type[Exception], what: str) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError as err:
        raise error(f"{path}: no such {what} file; check the path") from err
    except IsADirectoryError as err:
        raise error(f"{path}: is a folder, not a {what} file; give the path of the file") from err
    except OSError as err:
        raise error(
            f"{path}: cannot read ({err.strerror or err}); check the file's permissions"
        ) from err
    except ValueError as err:  # e.g. a NUL byte in a path that came from a config file
        raise error(f"{str(path)!r}: not a valid file path ({err})") from err


# --------------------------------------------------------------------------------------
# OBJ


@dataclasses.dataclass(frozen=True, eq=False)
class ObjMesh:
    """A mesh read from an OBJ file, with what is needed to write it back.

    Attributes
    ----------
    V : (n, 3) float64 array
        Vertex positions, in file order (marker indices refer to this order).
    F : (m, 3) int64 array
        Triangles (polygons fan-triangulated), 0-based vertex indices.
    polygon_of_triangle : (m,) int64 array
        For each triangle, the index of the polygon (``f`` line) it came from.
    polygon_sizes : (p,) int64 array
        Corner count of every polygon, in file order.
    corner_vn : (c,) int64 array
        Normal index of every polygon corner (0-based, -1 where none is given).
    n_normals : int
        Number of ``vn`` records.
    path : Path or None
        Where it was read from.
    faces_digest : str
        Hash of the face records as written; equal digests mean equal connectivity.
    """

    V: np.ndarray
    F: np.ndarray
    polygon_of_triangle: np.ndarray
    polygon_sizes: np.ndarray
    corner_vn: np.ndarray
    n_normals: int
    path: Path | None
    faces_digest: str = ""
    sha256: str = ""
    _lines: np.ndarray | None = dataclasses.field(repr=False, default=None)
    _v_lines: np.ndarray | None = dataclasses.field(repr=False, default=None)
    _vn_lines: np.ndarray | None = dataclasses.field(repr=False, default=None)
    _cr: bool = dataclasses.field(repr=False, default=False)

    @property
    def has_polygons(self) -> bool:
        """True if any face has more than three corners."""
        return bool(len(self.polygon_sizes) and self.polygon_sizes.max() > 3)


_WS = (ord(" "), ord("\t"), ord("\r"), ord("\v"), ord("\f"))


@dataclasses.dataclass(frozen=True)
class _ObjLines:
    """An OBJ file split into lines, with the line numbers of each record kind."""

    path: Path
    lines: np.ndarray  # object array of bytes, one per line (without "\n")
    kind: np.ndarray  # 1 v, 2 vn, 3 f, 0 anything else
    cr: bool
    sha256: str

    def numbers(self, k: int) -> np.ndarray:
        return np.flatnonzero(self.kind == k)

    def records(self, k: int) -> list[bytes]:
        return self.lines[self.kind == k].tolist()


def _split_obj(path: Path) -> _ObjLines:
    data = _read_bytes(path, MeshError, "mesh")
    if not data.strip():
        raise MeshError(f"{path}: the file is empty; an OBJ mesh needs 'v' and 'f' lines")
    if b"\0" in data[:65536]:
        raise MeshError(
            f"{path}: is a binary file, not a text OBJ mesh; export the mesh as OBJ"
        )
    lines = np.array(data.split(b"\n"), dtype=object)
    buf = np.frombuffer(data, np.uint8)
    # Line kinds from the first three bytes of every line, without a Python loop.
    starts = np.r_[0, np.flatnonzero(buf == 10) + 1]
    padded = np.r_[buf, np.zeros(3, np.uint8)]
    c0, c1, c2 = padded[starts], padded[starts + 1], padded[starts + 2]
    blank1 = (c1 == 32) | (c1 == 9)
    kind = np.zeros(len(starts), np.int8)
    kind[(c0 == ord("v")) & blank1] = 1
    kind[(c0 == ord("v")) & (c1 == ord("n")) & ((c2 == 32) | (c2 == 9))] = 2
    kind[(c0 == ord("f")) & blank1] = 3
    return _ObjLines(path, lines, kind, cr=b"\r\n" in data[:65536],
                     sha256=hashlib.sha256(data).hexdigest())


def _floats(records: list[bytes], path: Path, what: str, lines: np.ndarray) -> np.ndarray:
    """The three numbers after the keyword of every record -> (k, 3) array."""
    if not records:
        return np.zeros((0, 3))
    tokens = b" ".join(records).split()
    X = None
    try:
        if len(tokens) == 4 * len(records):
            X = np.array(tokens, dtype=object).reshape(-1, 4)[:, 1:].astype(np.float64)
        else:  # extra fields (v x y z w, vertex colours): take the first three
            rows = [r.split()[1:4] for r in records]
            if all(len(r) == 3 for r in rows):
                X = np.array(rows, dtype=np.float64)
    except ValueError:
        X = None
    if X is None:
        for i, r in enumerate(records):
            parts = r.split()[1:4]
            try:
                ok = len(parts) == 3 and all(isinstance(float(p), float) for p in parts)
            except ValueError:
                ok = False
            if not ok:
                raise MeshError(
                    f"{path}: line {lines[i] + 1}: a {what} needs three numbers, "
                    f"found {r.decode(errors='replace').strip()!r}"
                )
        raise MeshError(f"{path}: malformed {what} records")  # pragma: no cover
    bad = ~np.isfinite(X).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise MeshError(
            f"{path}: line {lines[i] + 1}: a {what} coordinate is not finite "
            f"({records[i].decode(errors='replace').strip()!r}); fix or remove it"
        )
    return X


def _corner_indices(
    records: list[bytes], path: Path, lines: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Corner count per face, and per corner the raw v and vn index (0 = none)."""
    joined = b"\n".join(r[2:] for r in records)
    buf = np.frombuffer(joined, np.uint8)
    newline = buf == 10
    sep = np.isin(buf, _WS) | newline
    token_start = ~sep & np.r_[True, sep[:-1]]
    sizes = np.bincount(np.cumsum(newline)[token_start], minlength=len(records))
    if (sizes < 3).any():
        i = int(np.flatnonzero(sizes < 3)[0])
        raise MeshError(
            f"{path}: line {lines[i] + 1}: a face needs at least 3 vertices, found "
            f"{int(sizes[i])} ({records[i].decode(errors='replace').strip()!r})"
        )
    n_corners = int(sizes.sum())
    try:
        if b"/" not in joined:
            v = np.array(joined.split(), dtype=np.int64)
            return sizes, v, np.zeros(n_corners, np.int64)
        # "a//c" -> "a/0/c" so every corner has the same field count; 0 is no valid index.
        fields = joined.replace(b"//", b"/0/").replace(b"/", b" ").split()
        width, rest = divmod(len(fields), n_corners)
        if rest == 0 and width in (2, 3) and joined.count(b"/") == (width - 1) * n_corners:
            table = np.array(fields, dtype=np.int64).reshape(n_corners, width)
            vn = table[:, 2] if width == 3 else np.zeros(n_corners, np.int64)
            return sizes, table[:, 0], vn
    except (ValueError, OverflowError):  # malformed or huge: the slow path says where
        pass
    return (sizes, *_corner_indices_slow(records, path, lines))


#: Larger OBJ indices cannot be valid (and would overflow int64 arithmetic).
_MAX_OBJ_INDEX = 2**62


def _corner_indices_slow(
    records: list[bytes], path: Path, lines: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-token parse for faces that mix ``v``, ``v/vt``, ``v//vn`` forms or are malformed."""
    v: list[int] = []
    vn: list[int] = []
    for i, rec in enumerate(records):
        for tok in rec.split()[1:]:
            parts = tok.split(b"/")
            try:
                if len(parts) > 3:
                    raise ValueError
                v.append(int(parts[0]))
                vn.append(int(parts[2]) if len(parts) > 2 and parts[2] else 0)
                if len(parts) > 1 and parts[1]:
                    int(parts[1])
            except ValueError:
                raise MeshError(
                    f"{path}: line {lines[i] + 1}: malformed face corner "
                    f"{tok.decode(errors='replace')!r} (expected v, v/vt, v//vn or v/vt/vn)"
                ) from None
            if max(abs(v[-1]), abs(vn[-1])) > _MAX_OBJ_INDEX:
                raise MeshError(
                    f"{path}: line {lines[i] + 1}: face corner {tok.decode(errors='replace')!r} "
                    "has an index out of range (far more than the file's records; OBJ indices "
                    "start at 1)"
                )
    return np.array(v, np.int64), np.array(vn, np.int64)


def _resolve(
    raw: np.ndarray, defined_before: np.ndarray, total: int, path: Path, what: str,
    corner_line: np.ndarray,
) -> np.ndarray:
    """OBJ indices (1-based, negative = relative to what is defined so far) -> 0-based."""
    idx = np.where(raw < 0, defined_before + raw, raw - 1)
    bad = (raw == 0) | (idx < 0) | (idx >= total)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise MeshError(
            f"{path}: line {corner_line[i] + 1}: {what} index {int(raw[i])} is out of range "
            f"(the file has {total} {what} records; OBJ indices start at 1)"
        )
    return idx


def read_obj(path: str | os.PathLike) -> ObjMesh:
    """Read an OBJ file, keeping its vertex order; polygons are fan-triangulated.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    ObjMesh

    Raises
    ------
    MeshError
        Missing, unreadable, empty or binary file, no vertices, no faces, an index
        out of range, a face with fewer than three corners, a non-numeric or
        non-finite coordinate.
    """
    path = Path(path)
    obj = _split_obj(path)
    v_lines, vn_lines, f_lines = obj.numbers(1), obj.numbers(2), obj.numbers(3)
    if not len(v_lines):
        raise MeshError(f"{path}: no vertices ('v' lines); is this an OBJ mesh?")
    if not len(f_lines):
        raise MeshError(
            f"{path}: no faces ('f' lines); deftransfer needs a surface mesh, not a point cloud"
        )
    V = _floats(obj.records(1), path, "vertex", v_lines)
    if len(vn_lines):
        _floats(obj.records(2), path, "normal", vn_lines)
    f_rec = obj.records(3)
    sizes, raw_v, raw_vn = _corner_indices(f_rec, path, f_lines)
    corner_line = np.repeat(f_lines, sizes)
    corner_v = _resolve(raw_v, np.cumsum(obj.kind == 1)[corner_line], len(V), path, "vertex",
                        corner_line)
    has_vn = raw_vn != 0
    corner_vn = np.full(len(raw_vn), -1, np.int64)
    if has_vn.any():
        corner_vn[has_vn] = _resolve(
            raw_vn[has_vn], np.cumsum(obj.kind == 2)[corner_line[has_vn]], len(vn_lines), path,
            "normal", corner_line[has_vn],
        )
    # Fan triangulation: polygon with k corners at offset o -> (o, o+j, o+j+1), j = 1..k-2.
    offsets = np.r_[0, np.cumsum(sizes)[:-1]]
    n_tri = sizes - 2
    poly = np.repeat(np.arange(len(sizes)), n_tri)
    j = np.arange(int(n_tri.sum())) - np.repeat(np.r_[0, np.cumsum(n_tri)[:-1]], n_tri) + 1
    o = offsets[poly]
    F = np.stack([corner_v[o], corner_v[o + j], corner_v[o + j + 1]], axis=1)
    return ObjMesh(
        V=V, F=F, polygon_of_triangle=poly, polygon_sizes=sizes, corner_vn=corner_vn,
        n_normals=len(vn_lines), path=path,
        faces_digest=hashlib.sha1(b"\n".join(f_rec)).hexdigest(), sha256=obj.sha256,
        _lines=obj.lines, _v_lines=v_lines, _vn_lines=vn_lines, _cr=obj.cr,
    )


def obj_layout(mesh: ObjMesh) -> dict[str, np.ndarray]:
    """The arrays besides ``V`` and ``F`` that :func:`reread_obj` needs to rebuild ``mesh``."""
    return {
        "polygon_sizes": mesh.polygon_sizes,
        "polygon_of_triangle": mesh.polygon_of_triangle,
        "corner_vn": mesh.corner_vn,
    }


def reread_obj(
    path: str | os.PathLike, *, V: np.ndarray, F: np.ndarray, sha256: str,
    layout: dict[str, np.ndarray],
) -> ObjMesh | None:
    """The mesh of an OBJ file read before, if the file is unchanged (else None).

    Only the line structure is read again (for writing results in the file's
    layout); vertices, faces and corner normals come from the earlier read,
    which saves parsing every number (0.09 s of the camel's 0.1 s).

    Raises
    ------
    MeshError
        The file cannot be read.
    """
    path = Path(path)
    obj = _split_obj(path)
    if obj.sha256 != sha256:
        return None
    return ObjMesh(
        V=V, F=F, polygon_of_triangle=layout["polygon_of_triangle"],
        polygon_sizes=layout["polygon_sizes"], corner_vn=layout["corner_vn"],
        n_normals=int((obj.kind == 2).sum()), path=path, sha256=obj.sha256,
        _lines=obj.lines, _v_lines=obj.numbers(1), _vn_lines=obj.numbers(2), _cr=obj.cr,
    )


def read_obj_pose(path: str | os.PathLike, reference: ObjMesh) -> np.ndarray:
    """Vertex positions of a pose of ``reference`` -> (n, 3) array.

    Face records byte-identical to the reference's are accepted without parsing
    them (the common case: one exporter wrote all poses); otherwise the pose is
    read in full and its triangles compared.

    Raises
    ------
    MeshError, PoseError
        Unreadable file, or a vertex count or connectivity that differs from the reference.
    """
    path = Path(path)
    obj = _split_obj(path)
    v_lines = obj.numbers(1)
    f_rec = obj.records(3)
    where = f" ({reference.path.name})" if reference.path else ""
    if len(v_lines) != len(reference.V):
        raise PoseError(
            f"{path}: has {len(v_lines)} vertices, the source reference{where} has "
            f"{len(reference.V)}; a pose must be the reference mesh re-posed"
        )
    if hashlib.sha1(b"\n".join(f_rec)).hexdigest() != reference.faces_digest:
        mesh = read_obj(path)
        if mesh.F.shape != reference.F.shape or not np.array_equal(mesh.F, reference.F):
            raise PoseError(
                f"{path}: its faces differ from the source reference{where}; a pose must "
                "keep the reference's connectivity (same faces, same vertex order)"
            )
        return mesh.V
    return _floats(obj.records(1), path, "vertex", v_lines)


def mesh_from_arrays(V: np.ndarray, F: np.ndarray) -> ObjMesh:
    """An :class:`ObjMesh` for arrays that came from no file (written as plain v/f lines)."""
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    m = len(F)
    return ObjMesh(
        V=V, F=F, polygon_of_triangle=np.arange(m), polygon_sizes=np.full(m, 3),
        corner_vn=np.full(3 * m, -1), n_normals=0, path=None,
    )


#: Significant digits written for coordinates, relative to the largest one in the file.
SIGNIFICANT_DIGITS = 9


def _format_rows(prefix: str, X: np.ndarray) -> list[bytes]:
    """``prefix x y z`` lines for the rows of X, as bytes.

    Fixed-point with ``SIGNIFICANT_DIGITS`` digits relative to the largest
    magnitude (so the precision follows the mesh's size, not its units), built
    digit by digit with numpy: five times faster than ``%``-formatting.
    """
    X = np.asarray(X, np.float64)
    if len(X) == 0:
        return []
    top = float(np.abs(X).max())
    int_digits = len(str(int(top))) if top >= 1 else 1
    decimals = max(SIGNIFICANT_DIGITS - (int(np.floor(np.log10(top))) + 1 if top > 0 else 0), 1)
    if int_digits + decimals > 17:  # beyond int64: astronomically large or tiny coordinates
        fmt = (prefix + " %.9g %.9g %.9g\n") * len(X)
        return (fmt % tuple(np.where(X == 0, 0.0, X).ravel().tolist())).encode().split(b"\n")[:-1]
    q = np.rint(np.abs(X) * 10.0**decimals).astype(np.int64)
    int_digits = max(int_digits, len(str(int(q.max() // 10**decimals))))
    # Each field: " ", a sign slot, the integer digits, ".", the decimals. Written
    # straight into the output buffer, least significant digit first, one scalar
    # division per digit (numpy's fast path); leading zeros become spaces and the
    # sign sits just left of the first digit.
    width = 3 + int_digits + decimals
    head = prefix.encode()
    line = np.full((len(X), len(head) + 3 * width + 1), ord(" "), np.uint8)
    line[:, : len(head)] = np.frombuffer(head, np.uint8)
    line[:, -1] = ord("\n")
    field = line[:, len(head) : -1].reshape(len(X), 3, width)
    negative = (X < 0) & (q > 0)
    placed = np.zeros(X.shape, bool)
    rest = q
    point = 2 + int_digits
    field[..., point] = ord(".")
    columns = [*range(width - 1, point, -1), *range(point - 1, 0, -1)]
    for i, col in enumerate(columns):
        quotient = rest // 10
        digit = (rest - quotient * 10).astype(np.uint8) + ord("0")
        if i <= decimals:  # decimals and the units digit are always written
            field[..., col] = digit
        else:
            done = rest == 0
            field[..., col] = np.where(
                done, np.where(negative & ~placed, ord("-"), ord(" ")), digit
            )
            placed |= done
        rest = quotient
    field[..., 1] = np.where(negative & ~placed, ord("-"), field[..., 1])
    return line.tobytes().split(b"\n")[:-1]


def _polygon_normals(mesh: ObjMesh, V: np.ndarray) -> np.ndarray:
    """Area-weighted normal of every polygon (sum of its fan triangles' cross products)."""
    a, b, c = V[mesh.F[:, 0]], V[mesh.F[:, 1]], V[mesh.F[:, 2]]
    tri_n = np.cross(b - a, c - a)
    if not mesh.has_polygons:
        return tri_n
    p = len(mesh.polygon_sizes)
    return np.stack(
        [np.bincount(mesh.polygon_of_triangle, tri_n[:, d], minlength=p) for d in range(3)], 1
    )


def recomputed_normals(mesh: ObjMesh, V: np.ndarray) -> np.ndarray:
    """New ``vn`` records for vertex positions ``V``, keeping the file's normal layout.

    Each normal record gets the area-weighted sum of the normals of the polygons
    whose corners use it: a smooth-shaded file (one record per vertex) gets vertex
    normals, a flat-shaded one (one record per face) face normals, and hard edges
    (split records) stay hard.
    """
    out = np.zeros((mesh.n_normals, 3))
    used = mesh.corner_vn >= 0
    if not used.any():
        return out
    corner_poly = np.repeat(np.arange(len(mesh.polygon_sizes)), mesh.polygon_sizes)
    pn = _polygon_normals(mesh, V)[corner_poly[used]]
    out = np.stack(
        [np.bincount(mesh.corner_vn[used], pn[:, d], minlength=mesh.n_normals) for d in range(3)],
        axis=1,
    )
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return np.divide(out, length, out=np.zeros_like(out), where=length > 0)


def obj_bytes(mesh: ObjMesh, V: np.ndarray, header: str = "") -> bytes:
    """The bytes of ``mesh``'s OBJ file with vertex positions ``V`` (and normals) replaced.

    Everything else (faces as written, ``vt``, materials, groups, comments, line
    endings) is kept. ``header`` lines are prepended as ``#`` comments.
    """
    V = np.asarray(V, np.float64)
    if V.shape != mesh.V.shape:
        raise ValueError(f"V has shape {V.shape}, the mesh has {mesh.V.shape}")
    eol = b"\r\n" if mesh._cr else b"\n"
    head = b"".join(b"# " + h.encode() + eol for h in header.splitlines())
    if mesh._lines is None:
        faces = ("f %d %d %d\n" * len(mesh.F)) % tuple((mesh.F + 1).ravel().tolist())
        return head + b"\n".join(_format_rows("v", V)) + b"\n" + faces.encode()
    lines = mesh._lines.copy()
    new_v = _format_rows("v", V)
    new_n = _format_rows("vn", recomputed_normals(mesh, V)) if mesh.n_normals else []
    if mesh._cr:
        new_v = [s + b"\r" for s in new_v]
        new_n = [s + b"\r" for s in new_n]
    lines[mesh._v_lines] = new_v
    if new_n:
        lines[mesh._vn_lines] = new_n
    return head + b"\n".join(lines.tolist())


def write_obj(path: str | os.PathLike, mesh: ObjMesh, V: np.ndarray, header: str = "") -> None:
    """Write ``mesh`` with vertex positions ``V`` to ``path`` atomically (see :func:`obj_bytes`)."""
    write_bytes_atomic(path, obj_bytes(mesh, V, header))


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


# --------------------------------------------------------------------------------------
# Markers


_MAX_INDEX = np.iinfo(np.int64).max


#: A single "source:target" marker written as a bare string (not a file name).
_ONE_MARKER = r"\s*\d+\s*[:,]\s*\d+\s*"


def _marker_index(value: Any, where: str) -> int:
    if isinstance(value, bool):
        raise MarkerError(f"{where}: {value!r} is not a vertex index")
    if isinstance(value, (int, np.integer)):
        out = int(value)
    elif isinstance(value, float) and value.is_integer():
        out = int(value)
    elif isinstance(value, str) and re.fullmatch(r"\s*[+-]?[0-9]{1,30}\s*", value):
        out = int(value)
    else:
        raise MarkerError(
            f"{where}: {value!r} is not a vertex index (expected a whole number, 0-based)"
        )
    if out < 0:
        raise MarkerError(f"{where}: vertex index {out} is negative (indices are 0-based)")
    if out > _MAX_INDEX:  # would overflow int64 arrays; no mesh has that many vertices
        raise MarkerError(
            f"{where}: vertex index {out} is out of range (far more than any mesh's vertex "
            "count; indices are 0-based)"
        )
    return out


def _marker_entry(entry: Any, where: str) -> tuple[int, int]:
    if isinstance(entry, str):
        parts = re.split(r"\s*[:,\s]\s*", entry.strip())
        if len(parts) != 2 or not all(parts):
            raise MarkerError(
                f"{where}: {entry!r} is not a marker (expected \"source:target\", e.g. \"12:40\")"
            )
        return _marker_index(parts[0], where), _marker_index(parts[1], where)
    if isinstance(entry, Mapping):
        if len(entry) != 1:
            raise MarkerError(
                f"{where}: {dict(entry)!r} is not a marker (expected one {{source: target}} pair)"
            )
        ((s, t),) = entry.items()
        return _marker_index(s, where), _marker_index(t, where)
    if isinstance(entry, Sequence) and not isinstance(entry, (bytes, bytearray)):
        if len(entry) != 2:
            raise MarkerError(f"{where}: {list(entry)!r} is not a [source, target] pair")
        return _marker_index(entry[0], where), _marker_index(entry[1], where)
    raise MarkerError(
        f"{where}: {entry!r} is not a marker (use \"source:target\", [source, target] "
        "or {source: target})"
    )


def parse_markers(obj: Any, where: str) -> np.ndarray:
    """Markers from a parsed YAML value -> (k, 2) int64 array of (source, target) indices.

    Accepts a list of ``"s:t"`` strings, ``[s, t]`` pairs or ``{s: t}`` mappings, or
    one mapping ``{s: t, ...}``. Exact repeats are dropped.

    Raises
    ------
    MarkerError
        Malformed entries, negative or non-integer indices, one source vertex given
        two targets, or no markers at all.
    """
    if isinstance(obj, Mapping):
        items = [_marker_entry({k: v}, f"{where}[{k!r}]") for k, v in obj.items()]
    elif isinstance(obj, Sequence) and not isinstance(obj, (str, bytes)):
        items = [_marker_entry(e, f"{where}[{i}]") for i, e in enumerate(obj)]
    elif obj is None:
        items = []
    else:
        raise MarkerError(f"{where}: expected a list of markers, found {type(obj).__name__}")
    return _checked_markers(items, where)


def _checked_markers(items: list[tuple[int, int]], where: str) -> np.ndarray:
    if not items:
        raise MarkerError(f"{where}: no markers; give at least one source:target vertex pair")
    return unique_markers(np.array(items, np.int64), where)


def read_markers(path: str | os.PathLike) -> np.ndarray:
    """Read a marker file -> (k, 2) int64 array of 0-based (source, target) vertex indices.

    Formats: YAML (``.yml``/``.yaml``, a ``markers:`` key or a bare list/mapping),
    ``.txt`` (``source target  # comment`` per line) and ``.cons`` (first line a
    count, then ``source, target`` per line).

    Raises
    ------
    MarkerError
    """
    path = Path(path)
    data = _read_bytes(path, MarkerError, "marker")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise MarkerError(f"{path}: not a text file") from err
    suffix = path.suffix.lower()
    if suffix == ".txt":
        return _markers_txt(text, path)
    if suffix == ".cons":
        return _markers_cons(text, path)
    obj = _load_yaml(text, path, MarkerError)
    if isinstance(obj, Mapping) and "markers" in obj:
        value = obj["markers"]
        if isinstance(value, str) and not re.fullmatch(_ONE_MARKER, value):
            # A config whose markers live in another file, relative to it.
            inner = path.parent / value
            if inner.resolve() == path.resolve():
                raise MarkerError(f"{path}: markers: refers to itself")
            return read_markers(inner)
        return parse_markers(value, f"{path}: markers")
    if isinstance(obj, Mapping) and ("source" in obj or "target" in obj):
        raise MarkerError(f"{path}: has no 'markers:' list")
    return parse_markers(obj, str(path))


def _markers_txt(text: str, path: Path) -> np.ndarray:
    items = []
    for i, line in enumerate(text.splitlines()):
        body = line.split("#", 1)[0].strip()
        if not body:
            continue
        parts = re.split(r"[\s,:]+", body)
        if len(parts) != 2:
            raise MarkerError(
                f"{path}: line {i + 1}: expected 'source target', found {line.strip()!r}"
            )
        where = f"{path}: line {i + 1}"
        items.append((_marker_index(parts[0], where), _marker_index(parts[1], where)))
    return _checked_markers(items, str(path))


def _markers_cons(text: str, path: Path) -> np.ndarray:
    lines = [ln.strip() for ln in text.splitlines()]
    numbered = [(i, ln) for i, ln in enumerate(lines) if ln and not ln.startswith("#")]
    if not numbered:
        raise MarkerError(f"{path}: empty; expected a count line, then 'source, target' lines")
    i0, first = numbered[0]
    count = _marker_index(first, f"{path}: line {i0 + 1} (the marker count)")
    items = []
    for i, ln in numbered[1:]:
        parts = [p for p in re.split(r"[\s,]+", ln) if p]
        if len(parts) != 2:
            raise MarkerError(f"{path}: line {i + 1}: expected 'source, target', found {ln!r}")
        where = f"{path}: line {i + 1}"
        items.append((_marker_index(parts[0], where), _marker_index(parts[1], where)))
    if len(items) != count:
        raise MarkerError(
            f"{path}: the first line says {count} markers but {len(items)} follow; fix the count"
        )
    return _checked_markers(items, str(path))


def _load_yaml(text: str, path: Path, error: type[Exception]) -> Any:
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        at = f" (line {mark.line + 1})" if mark is not None else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise error(f"{path}: not valid YAML{at}: {problem}") from err
    except (ValueError, TypeError, OverflowError) as err:
        # PyYAML's constructors raise these for well-formed but impossible values
        # ("!!int 1.5", "2001-02-30", integers of more than 4300 digits).
        raise error(f"{path}: not valid YAML: {err}; fix the value") from err
    except RecursionError as err:
        raise error(f"{path}: not valid YAML: nested too deeply") from err


# --------------------------------------------------------------------------------------
# Configs


@dataclasses.dataclass(frozen=True)
class Config:
    """A job: source reference and poses, target reference, markers, settings.

    Paths are absolute (resolved relative to the config file).
    """

    path: Path
    source_reference: Path
    source_poses: tuple[Path, ...]
    target_reference: Path
    target_poses: tuple[Path, ...]
    markers: np.ndarray
    settings: Mapping[str, Any]
    pose_scale: float | str | None


def read_yaml_mapping(path: str | os.PathLike, error: type[Exception] = ConfigError) -> dict:
    """Read a YAML file whose top level must be a mapping."""
    path = Path(path)
    data = _read_bytes(path, error, "YAML")
    obj = _load_yaml(data.decode("utf-8", errors="replace"), path, error)
    if obj is None:
        obj = {}
    if not isinstance(obj, Mapping):
        raise error(f"{path}: expected a YAML mapping at the top level, found {type(obj).__name__}")
    return dict(obj)


def read_config(path: str | os.PathLike) -> Config:
    """Read a job config (the layout of ``../shared/data/*/markers-*.yml``).

    ``source: {reference, poses, pose_scale}``, ``target: {reference, poses}``,
    ``markers: [...]`` and an optional ``settings: {...}`` mapping. Relative paths
    are relative to the config file.

    Raises
    ------
    ConfigError, MarkerError
    """
    path = Path(os.path.abspath(path))
    obj = read_yaml_mapping(path)
    base = path.parent

    def section(name: str) -> Mapping:
        sec = obj.get(name)
        if not isinstance(sec, Mapping):
            raise ConfigError(f"{path}: needs a '{name}:' mapping with a 'reference:' mesh")
        return sec

    def one_path(value: Any, where: str) -> Path:
        if not isinstance(value, (str, os.PathLike)) or not str(value).strip():
            raise ConfigError(f"{path}: {where}: expected a file path, found {value!r}")
        if "\0" in str(value):
            raise ConfigError(f"{path}: {where}: {value!r} is not a usable path (a NUL byte)")
        try:
            # abspath, not resolve: a linked data folder keeps the names the config uses
            return Path(os.path.abspath(base / Path(value).expanduser()))
        except (RuntimeError, ValueError, OSError) as err:  # "~nobody/x", NUL bytes, loops
            raise ConfigError(f"{path}: {where}: {value!r} is not a usable path ({err})") from err

    def path_list(value: Any, where: str) -> tuple[Path, ...]:
        if value is None:
            return ()
        if isinstance(value, (str, os.PathLike)):
            value = [value]
        if not isinstance(value, Sequence):
            raise ConfigError(f"{path}: {where}: expected a list of file paths")
        return tuple(one_path(v, f"{where}[{i}]") for i, v in enumerate(value))

    src, tgt = section("source"), section("target")
    if "reference" not in src or "reference" not in tgt:
        raise ConfigError(f"{path}: 'source:' and 'target:' each need a 'reference:' mesh path")
    if "markers" not in obj:
        raise ConfigError(f"{path}: needs a 'markers:' list of source:target vertex pairs")
    markers_value = obj["markers"]
    if isinstance(markers_value, str) and not re.fullmatch(_ONE_MARKER, markers_value):
        markers = read_markers(one_path(markers_value, "markers"))
    else:
        markers = parse_markers(markers_value, f"{path}: markers")
    settings = obj.get("settings") or {}
    if not isinstance(settings, Mapping):
        raise ConfigError(f"{path}: settings: expected a mapping of setting: value")
    scale = src.get("pose_scale")
    if scale is not None and scale != "auto":
        if (isinstance(scale, bool) or not isinstance(scale, (int, float))
                or not 0 < scale < float("inf")):
            raise ConfigError(
                f"{path}: source.pose_scale: expected a positive number or 'auto', found {scale!r}"
            )
        scale = float(scale)
    return Config(
        path=path,
        source_reference=one_path(src["reference"], "source.reference"),
        source_poses=path_list(src.get("poses"), "source.poses"),
        target_reference=one_path(tgt["reference"], "target.reference"),
        target_poses=path_list(tgt.get("poses"), "target.poses"),
        markers=markers,
        settings=dict(settings),
        pose_scale=scale,
    )

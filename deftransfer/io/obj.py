"""OBJ meshes: a vectorised reader that keeps the file's layout, and a writer that uses it.

:func:`read_obj` gives a :class:`~deftransfer.mesh.Mesh` whose ``layout`` (an
:class:`~deftransfer.mesh.ObjLayout`) holds the file's polygons, corner normals and
lines; :func:`obj_bytes` writes new positions into them.

The reader is vectorised (numpy over the file's lines and bytes) rather than
built on pywavefront: pywavefront parses every line in Python (0.40 s for the
camel against 0.14 s here), drops the corner-level ``v/vt/vn`` indices the
writer needs to keep a file's layout, and raises untyped exceptions on bad
input. The tests use it as an independent check of this reader.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import re
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from ..errors import MeshError, PoseError, printable, quoted
from ..geometry import vertex_normals
from ..mesh import Mesh, ObjLayout, Parts, PoseHeader, PoseSet
from .atomic import write_bytes_atomic
from .files import read_bytes
from .frames import FileSequenceFrames
from .sinks import Counter, NewFile, Sink, written_files

_WS = (ord(" "), ord("\t"), ord("\r"), ord("\v"), ord("\f"))


@dataclasses.dataclass(frozen=True)
class _ObjLines:
    """An OBJ file split into lines, with the line numbers of each record kind."""

    path: Path
    lines: np.ndarray  # object array of bytes, one per line (without "\n")
    kind: np.ndarray  # 1 v, 2 vn, 3 f, 4 o, 5 g, 6 usemtl, 0 anything else
    cr: bool
    sha256: str

    def numbers(self, k: int) -> np.ndarray:
        return np.flatnonzero(self.kind == k)

    def records(self, k: int) -> list[bytes]:
        return self.lines[self.kind == k].tolist()


def _keyword_lines(data: bytes, keyword: bytes) -> np.ndarray:
    """Which lines of ``data`` start with ``keyword`` and a blank: a (lines,) bool array.

    From the first bytes of every line, without a Python loop over the lines.
    """
    buf = np.frombuffer(data, np.uint8)
    starts = np.r_[0, np.flatnonzero(buf == 10) + 1]
    padded = np.r_[buf, np.zeros(len(keyword) + 1, np.uint8)]
    hit = np.ones(len(starts), bool)
    for i, byte in enumerate(keyword):
        hit &= padded[starts + i] == byte
    after = padded[starts + len(keyword)]
    return hit & ((after == 32) | (after == 9))


def _split_obj(path: Path) -> _ObjLines:
    data = read_bytes(path, MeshError, "mesh")
    if not data.strip():
        raise MeshError(f"{path}: the file is empty; an OBJ mesh needs 'v' and 'f' lines")
    if b"\0" in data[:65536]:
        raise MeshError(
            f"{path}: is a binary file, not a text OBJ mesh; export the mesh as OBJ"
        )
    lines = np.array(data.split(b"\n"), dtype=object)
    kind = np.zeros(len(lines), np.int8)
    for k, keyword in ((1, b"v"), (2, b"vn"), (3, b"f"), (4, b"o"), (5, b"g"), (6, b"usemtl")):
        kind[_keyword_lines(data, keyword)] = k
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
                    f"found {quoted(r.decode(errors='replace').strip())}"
                )
        raise MeshError(f"{path}: malformed {what} records")  # pragma: no cover
    bad = ~np.isfinite(X).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise MeshError(
            f"{path}: line {lines[i] + 1}: a {what} coordinate is not finite "
            f"({quoted(records[i].decode(errors='replace').strip())}); fix or remove it"
        )
    return X


def _corner_indices(
    records: list[bytes], path: Path, lines: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Corner count per face, and per corner the raw v, vn and vt index (0 = none)."""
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
            f"{int(sizes[i])} ({quoted(records[i].decode(errors='replace').strip())})"
        )
    n_corners = int(sizes.sum())
    try:
        if b"/" not in joined:
            v = np.array(joined.split(), dtype=np.int64)
            none = np.zeros(n_corners, np.int64)
            return sizes, v, none, none
        # "a//c" -> "a/0/c" so every corner has the same field count; 0 is no valid index.
        fields = joined.replace(b"//", b"/0/").replace(b"/", b" ").split()
        width, rest = divmod(len(fields), n_corners)
        if rest == 0 and width in (2, 3) and joined.count(b"/") == (width - 1) * n_corners:
            table = np.array(fields, dtype=np.int64).reshape(n_corners, width)
            vn = table[:, 2] if width == 3 else np.zeros(n_corners, np.int64)
            return sizes, table[:, 0], vn, table[:, 1]
    except (ValueError, OverflowError):  # malformed or huge: the slow path says where
        pass
    return (sizes, *_corner_indices_slow(records, path, lines))


#: Larger OBJ indices cannot be valid (and would overflow int64 arithmetic).
_MAX_OBJ_INDEX = 2**62


def _corner_indices_slow(
    records: list[bytes], path: Path, lines: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-token parse for faces that mix ``v``, ``v/vt``, ``v//vn`` forms or are malformed."""
    v: list[int] = []
    vn: list[int] = []
    vt: list[int] = []
    for i, rec in enumerate(records):
        for tok in rec.split()[1:]:
            parts = tok.split(b"/")
            try:
                if len(parts) > 3:
                    raise ValueError
                v.append(int(parts[0]))
                vn.append(int(parts[2]) if len(parts) > 2 and parts[2] else 0)
                vt.append(int(parts[1]) if len(parts) > 1 and parts[1] else 0)
            except ValueError:
                raise MeshError(
                    f"{path}: line {lines[i] + 1}: malformed face corner "
                    f"{quoted(tok.decode(errors='replace'))} (expected v, v/vt, v//vn or v/vt/vn)"
                ) from None
            if max(abs(v[-1]), abs(vn[-1])) > _MAX_OBJ_INDEX:
                raise MeshError(
                    f"{path}: line {lines[i] + 1}: face corner {quoted(tok)} "
                    "has an index out of range (far more than the file's records; OBJ indices "
                    "start at 1)"
                )
    return np.array(v, np.int64), np.array(vn, np.int64), np.array(vt, np.int64)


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


def fan_corners(sizes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fan triangulation of polygons with ``sizes`` corners, in corner numbers.

    Returns the polygon of every triangle, (m,), and its three corners, (m, 3),
    numbered over all polygons' corners in file order: the polygon with k corners
    at offset o gives (o, o+j, o+j+1), j = 1..k-2.
    """
    offsets = np.r_[0, np.cumsum(sizes)[:-1]]
    n_tri = sizes - 2
    poly = np.repeat(np.arange(len(sizes)), n_tri)
    j = np.arange(int(n_tri.sum())) - np.repeat(np.r_[0, np.cumsum(n_tri)[:-1]], n_tri) + 1
    o = offsets[poly]
    return poly, np.stack([o, o + j, o + j + 1], axis=1)


def read_obj(path: str | os.PathLike) -> Mesh:
    """Read an OBJ file, keeping its vertex order; polygons are fan-triangulated.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    Mesh
        With the file's :class:`~deftransfer.mesh.ObjLayout`.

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
    sizes, raw_v, raw_vn, _ = _corner_indices(f_rec, path, f_lines)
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
    poly, corners = fan_corners(sizes)
    F = corner_v[corners]
    return Mesh(
        V, F, path=path, faces_digest=hashlib.sha1(b"\n".join(f_rec)).hexdigest(),
        sha256=obj.sha256,
        layout=ObjLayout(polygon_sizes=sizes, polygon_of_triangle=poly, corner_vn=corner_vn,
                         lines=obj.lines, v_lines=v_lines, vn_lines=vn_lines, crlf=obj.cr),
        parts=_obj_parts(obj, f_lines, poly),
    )


#: The statements that name an OBJ file's parts, most specific first.
_PART_KINDS = ((4, "object"), (5, "group"), (6, "material"))


def _obj_parts(obj: _ObjLines, f_lines: np.ndarray, poly: np.ndarray) -> Parts | None:
    """The file's parts: its objects (``o``) if it names several, else its groups
    (``g``), else its materials (``usemtl``); one of them if the file names only one
    part; None if it names none. A face is in the part of the statement above it."""
    found = []
    for k, kind in _PART_KINDS:
        lines = obj.numbers(k)
        if not len(lines):
            continue
        words = [ln.split(maxsplit=1) for ln in obj.lines[lines].tolist()]
        named = [w[1].strip().decode("utf-8", errors="replace") if len(w) > 1 else ""
                 for w in words]
        of_polygon = np.searchsorted(lines, f_lines) - 1  # -1: before the first one
        used = np.unique(of_polygon)
        names = tuple(dict.fromkeys(
            ["" if i < 0 else named[i] for i in used.tolist()]))
        number = {n: i for i, n in enumerate(names)}
        of_statement = np.array([number.get(n, -1) for n in named] + [number.get("", -1)],
                                np.int64)
        parts = Parts(names, of_statement[of_polygon][poly], kind)
        if len(names) > 1:
            return parts
        found.append(parts)
    return found[0] if found else None


def obj_polygon_arrays(mesh: Mesh) -> dict[str, np.ndarray]:
    """The arrays besides ``V`` and ``F`` that :func:`reread_obj` needs to rebuild ``mesh``."""
    return {
        "polygon_sizes": mesh.polygon_sizes,
        "polygon_of_triangle": mesh.polygon_of_triangle,
        "corner_vn": mesh.corner_vn,
    }


def reread_obj(
    path: str | os.PathLike, *, V: np.ndarray, F: np.ndarray, sha256: str,
    layout: dict[str, np.ndarray],
) -> Mesh | None:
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
    return Mesh(
        V, F, path=path, sha256=obj.sha256,
        layout=ObjLayout(polygon_sizes=layout["polygon_sizes"],
                         polygon_of_triangle=layout["polygon_of_triangle"],
                         corner_vn=layout["corner_vn"], lines=obj.lines,
                         v_lines=obj.numbers(1), vn_lines=obj.numbers(2), crlf=obj.cr),
        parts=_obj_parts(obj, obj.numbers(3), layout["polygon_of_triangle"]),
    )


def read_obj_pose(path: str | os.PathLike, reference: Mesh) -> np.ndarray:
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


def recomputed_normals(mesh: Mesh, V: np.ndarray) -> np.ndarray:
    """New ``vn`` records for vertex positions ``V``, keeping the file's normal layout.

    Each normal record gets the area-weighted sum of the normals of the polygons
    whose corners use it (:func:`~deftransfer.geometry.vertex_normals` over the
    file's corners): a smooth-shaded file (one record per vertex) gets vertex
    normals, a flat-shaded one (one record per face) face normals, and hard edges
    (split records) stay hard.
    """
    return vertex_normals(V, mesh.F, polygon_sizes=mesh.polygon_sizes,
                          polygon_of_triangle=mesh.polygon_of_triangle,
                          corner_vertex=mesh.corner_vn, n=mesh.n_normals)


def obj_bytes(mesh: Mesh, V: np.ndarray, header: str = "") -> bytes:
    """The bytes of ``mesh``'s OBJ file with vertex positions ``V`` (and normals) replaced.

    Everything else (faces as written, ``vt``, materials, groups, comments, line
    endings) is kept. ``header`` lines are prepended as ``#`` comments.
    """
    V = np.asarray(V, np.float64)
    if V.shape != mesh.V.shape:
        raise ValueError(f"V has shape {V.shape}, the mesh has {mesh.V.shape}")
    layout = mesh.layout
    eol = b"\r\n" if layout is not None and layout.crlf else b"\n"
    head = b"".join(b"# " + h.encode() + eol for h in header.splitlines())
    if layout is None:
        faces = ("f %d %d %d\n" * len(mesh.F)) % tuple((mesh.F + 1).ravel().tolist())
        return head + b"\n".join(_format_rows("v", V)) + b"\n" + faces.encode()
    lines = layout.lines.copy()
    new_v = _format_rows("v", V)
    new_n = _format_rows("vn", recomputed_normals(mesh, V)) if mesh.n_normals else []
    if layout.crlf:
        new_v = [s + b"\r" for s in new_v]
        new_n = [s + b"\r" for s in new_n]
    lines[layout.v_lines] = new_v
    if new_n:
        lines[layout.vn_lines] = new_n
    return head + b"\n".join(lines.tolist())


def with_materials_for(mesh: Mesh, out_dir: str | os.PathLike) -> Mesh:
    """``mesh`` with its ``mtllib`` lines naming the material files for OBJ files in ``out_dir``.

    A result keeps its target's ``mtllib x.mtl``, which names a file beside the
    target: written into another folder, it would find no ``x.mtl`` there (Blender
    then shows every material grey). So each relative material file that exists
    beside the target is named by its path relative to ``out_dir`` (absolute where
    there is none, e.g. on another drive). Nothing is copied: the ``.mtl`` names its
    textures relative to itself, so they are found too, no file is written beside
    the results (none of the user's can be overwritten), and edits to the
    materials show in every result. Lines naming a missing file are left as written.

    Returns
    -------
    Mesh
        ``mesh`` itself when nothing changes.
    """
    if mesh.layout is None or mesh.path is None:
        return mesh
    base = Path(os.path.abspath(mesh.path)).parent
    out = Path(os.path.abspath(out_dir))

    def linked(name: str) -> str:
        original = base / name
        if Path(name).is_absolute() or not original.is_file():
            return name
        try:
            return Path(os.path.relpath(original, out)).as_posix()
        except ValueError:  # another drive: no relative path
            return original.as_posix()

    return with_mtllib_renamed(mesh, linked)


def with_mtllib_renamed(mesh: Mesh, rename: Callable[[str], str]) -> Mesh:
    """``mesh`` with every material library its ``mtllib`` lines name, ``name``, named
    ``rename(name)`` instead (the line's other words and its ending kept).

    Returns
    -------
    Mesh
        ``mesh`` itself when nothing changes (or it has no OBJ layout).
    """
    layout = mesh.layout
    if layout is None:
        return mesh
    lines = layout.lines
    starts = np.char.startswith(lines.astype(bytes), b"mtllib")
    changed = None
    for i in np.flatnonzero(starts):
        line = lines[i]
        cr = line.endswith(b"\r")
        words = line.rstrip(b"\r").split()
        if words[0] != b"mtllib" or len(words) < 2:
            continue
        names = [rename(word.decode("utf-8", errors="surrogateescape")) for word in words[1:]]
        new = ("mtllib " + " ".join(names)).encode("utf-8", errors="surrogateescape")
        new += b"\r" if cr else b""
        if new != line:
            if changed is None:
                changed = lines.copy()
            changed[i] = new
    if changed is None:
        return mesh
    return dataclasses.replace(mesh, layout=dataclasses.replace(layout, lines=changed))


def write_obj(path: str | os.PathLike, mesh: Mesh, V: np.ndarray, header: str = "") -> None:
    """Write ``mesh`` with vertex positions ``V`` to ``path`` atomically (see :func:`obj_bytes`)."""
    write_bytes_atomic(path, obj_bytes(mesh, V, header))


def _in_threads(fn, items):
    """``map(fn, items)`` on up to two threads, in order (numpy releases the GIL in
    most of the formatting: 10 camel OBJs take 0.19 s instead of 0.28 s)."""
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(max_workers=min(2, os.cpu_count() or 1))
    try:
        yield from pool.map(fn, items)
    finally:  # stopped early (an error, a signal): drop the items not started
        pool.shutdown(wait=True, cancel_futures=True)


#: The first comment line of a result OBJ: "deftransfer <version>: <target> in the pose of ...".
_RESULT_LINE = re.compile(rb"#\s*deftransfer [^:\n]*: (.+) in the pose of ")
_TARGET_LINE = re.compile(rb"#\s*target: (.+)")


def result_header(*, target: Path | None, pose: str, correspondence: str, version: str) -> str:
    """The header comment of a result OBJ: what made it, from which target and pose.

    :func:`result_target` reads it back, so a later run knows the file is a result
    it may replace.
    """
    # Names are escaped: a newline in a file name must not end the comment.
    name = printable(target.name) if target else "target"
    lines = [f"deftransfer {version}: {name} in the pose of {printable(pose)}",
             f"correspondence: {printable(correspondence)}; only vertex positions (and "
             "normals) differ from the target file"]
    if target is not None:
        lines.append(f"target: {printable(os.path.abspath(target))}")
    return "\n".join(lines)


def result_target(path: str | os.PathLike) -> str | None:
    """The target named by a result OBJ's header (its absolute path, or for results of
    older versions its file name, as :func:`~deftransfer.errors.printable` shows it);
    None if the file is not a result of deftransfer."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError:
        return None
    lines = head.replace(b"\r", b"").split(b"\n")[:4]
    first = _RESULT_LINE.match(lines[0]) if lines else None
    if first is None:
        return None
    for line in lines[1:]:
        found = _TARGET_LINE.fullmatch(line)
        if found:
            return found.group(1).decode("utf-8", "replace")
    return first.group(1).decode("utf-8", "replace")


class _ObjSink:
    """OBJ results written as they come: a file per pose (formatted on two threads)."""

    def __init__(self, new_file: NewFile, header: PoseHeader) -> None:
        self.new_file, self.mesh = new_file, header.mesh
        self.count = Counter(header)
        self.written: list[tuple[str, int]] = []

    def write(self, V: np.ndarray, names: tuple[str, ...], comments: tuple[str, ...]) -> None:
        self.count.add(V)
        texts = _in_threads(lambda item: obj_bytes(self.mesh, item[0], item[1]),
                            zip(V, comments, strict=True))
        for name, text in zip(names, texts, strict=True):
            with self.new_file(f"{name}.obj") as fh:
                fh.write(text)
            self.written.append((f"{name}.obj", len(text)))

    def close(self) -> list[tuple[str, int]]:
        self.count.check()
        return self.written

    def abort(self) -> None:
        """Nothing is open between chunks."""


def obj_sink(new_file: NewFile, header: PoseHeader) -> Sink:
    """The streaming writer of the ``obj`` format (:mod:`deftransfer.io.sinks`):
    ``<pose name>.obj`` for every pose, in the layout of the posed mesh's file, each
    with its comment as the header."""
    return _ObjSink(new_file, header)


def obj_files(poses: PoseSet) -> Iterator[tuple[str, bytes]]:
    """``<name>.obj`` for every pose, in the layout of the posed mesh's file."""
    return written_files(obj_sink, poses)


def obj_poses(path: Path, reference: Mesh) -> tuple[list[str], FileSequenceFrames]:
    """One pose, named after the file: ``([stem], (1, n, 3) frames)``, checked now and
    read again when its frame is asked for (a sequence of OBJs is not held in memory)."""
    read_obj_pose(path, reference)
    return [Path(path).stem], FileSequenceFrames(
        [Path(path)], len(reference.V), lambda p: read_obj_pose(p, reference))


@dataclasses.dataclass(frozen=True, eq=False)
class ObjSurface:
    """What a renderer needs from an OBJ file besides positions: UVs and materials.

    Attributes
    ----------
    uv : (t, 2) float64 array
        The ``vt`` records (u, v), in file order.
    corner_vt : (c,) int64 array
        UV index of every polygon corner (0-based, -1 where none is given).
    polygon_material : (p,) int64 array
        Index into ``material_names`` of every polygon's ``usemtl`` (-1 for none).
    material_names : tuple of str
        The materials used, in order of first use.
    material_libraries : tuple of Path
        The ``mtllib`` files named, resolved relative to the OBJ file.
    """

    uv: np.ndarray
    corner_vt: np.ndarray
    polygon_material: np.ndarray
    material_names: tuple[str, ...]
    material_libraries: tuple[Path, ...]


def _uv_floats(records: list[bytes], path: Path, lines: np.ndarray) -> np.ndarray:
    """The first two numbers of every ``vt`` record -> (t, 2) array."""
    tokens = b" ".join(records).split()
    for width in (3, 4):
        if len(tokens) == width * len(records):
            try:
                X = np.array(tokens, dtype=object).reshape(-1, width)[:, 1:3].astype(np.float64)
            except ValueError:
                break
            if np.isfinite(X).all():
                return X
    for i, r in enumerate(records):
        try:
            np.array(r.split()[1:3], dtype=np.float64).reshape(2)
        except ValueError:
            raise MeshError(f"{path}: line {lines[i] + 1}: a texture coordinate needs two "
                            f"numbers, found {r.decode(errors='replace').strip()!r}") from None
    return np.array([r.split()[1:3] for r in records], dtype=np.float64)


def obj_surface(mesh: Mesh) -> ObjSurface:
    """The UVs and materials of the OBJ file ``mesh`` was read from (none without a file).

    Raises
    ------
    MeshError
        A malformed ``vt`` record or UV index.
    """
    layout = mesh.layout
    n_corners = int(mesh.polygon_sizes.sum())
    if layout is None:
        return ObjSurface(np.zeros((0, 2)), np.full(n_corners, -1), np.full(
            len(mesh.polygon_sizes), -1), (), ())
    path = mesh.path or Path("mesh.obj")
    data = b"\n".join(layout.lines.tolist())
    f_lines = np.flatnonzero(_keyword_lines(data, b"f"))
    is_vt = _keyword_lines(data, b"vt")
    vt_lines = np.flatnonzero(is_vt)
    uv = _uv_floats(layout.lines[vt_lines].tolist(), path, vt_lines)
    corner_vt = np.full(n_corners, -1, np.int64)
    if len(uv):  # the faces are parsed again only for their UV indices
        sizes, _, _, raw_vt = _corner_indices(layout.lines[f_lines].tolist(), path, f_lines)
        has_vt = raw_vt != 0
        corner_line = np.repeat(f_lines, sizes)[has_vt]
        corner_vt[has_vt] = _resolve(raw_vt[has_vt], np.cumsum(is_vt)[corner_line], len(uv),
                                     path, "texture coordinate", corner_line)
    use_lines = np.flatnonzero(_keyword_lines(data, b"usemtl"))
    used = [ln.split(maxsplit=1)[1].strip().decode(errors="replace")
            if len(ln.split()) > 1 else "" for ln in layout.lines[use_lines].tolist()]
    names = tuple(dict.fromkeys(n for n in used if n))
    number = {n: i for i, n in enumerate(names)}
    of_use = np.array([number.get(n, -1) for n in used] + [-1], np.int64)
    polygon_material = of_use[np.searchsorted(use_lines, f_lines) - 1]
    libraries = []
    for ln in layout.lines[np.flatnonzero(_keyword_lines(data, b"mtllib"))].tolist():
        libraries += [path.parent / n.decode(errors="replace") for n in ln.split()[1:]]
    return ObjSurface(uv, corner_vt, polygon_material, names, tuple(dict.fromkeys(libraries)))

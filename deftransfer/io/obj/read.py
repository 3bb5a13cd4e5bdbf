"""OBJ meshes and poses in: a vectorised reader that keeps the file's layout.

:func:`read_obj` gives a :class:`~deftransfer.mesh.Mesh` with the file's polygons and
normal records (:class:`~deftransfer.mesh.Polygons`), its parts and materials, and its
lines (:class:`~.surface.ObjExtra`), which the writer fills with new positions.

The reader is vectorised (numpy over the file's lines and bytes) rather than
built on pywavefront: pywavefront parses every line in Python (0.40 s for the
camel against 0.14 s here), drops the corner-level ``v/vt/vn`` indices the
writer needs to keep a file's layout, and raises untyped exceptions on bad
input. The tests use it as an independent check of this reader.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

from ...errors import MeshError, PoseError
from ...geometry import fan_corners
from ...mesh import Mesh, Parts, Polygons
from ..frames import FileSequenceFrames
from .records import ObjLines, corner_indices, keyword_lines, record_floats, resolve, split_obj
from .surface import ObjExtra, obj_surface


def read_obj(path: str | os.PathLike, *, data: bytes | None = None) -> Mesh:
    """Read an OBJ file, keeping its vertex order; polygons are fan-triangulated.

    Parameters
    ----------
    path : str or path-like
    data : bytes, optional
        The file's bytes, read already (a file kept compressed): ``path`` only names it.

    Returns
    -------
    Mesh
        With the file's polygons, parts, materials and lines.

    Raises
    ------
    MeshError
        Missing, unreadable, empty or binary file, no vertices, no faces, an index
        out of range, a face with fewer than three corners, a non-numeric or
        non-finite coordinate.
    """
    path = Path(path)
    obj = split_obj(path, data)
    v_lines, vn_lines, f_lines = obj.numbers(1), obj.numbers(2), obj.numbers(3)
    if not len(v_lines):
        raise MeshError(f"{path}: no vertices ('v' lines); is this an OBJ mesh?")
    if not len(f_lines):
        lines = int(keyword_lines(b"\n".join(obj.lines.tolist()), b"l").sum())
        holds = f" and {lines} polylines ('l' lines)" if lines else ""
        raise MeshError(
            f"{path}: no faces ('f' lines): it holds {len(v_lines)} vertices{holds}; "
            "deftransfer needs a surface mesh, not a point cloud or curves"
        )
    V = record_floats(obj.records(1), path, "vertex", v_lines)
    if len(vn_lines):
        record_floats(obj.records(2), path, "normal", vn_lines)
    f_rec = obj.records(3)
    sizes, raw_v, raw_vn, _ = corner_indices(f_rec, path, f_lines)
    corner_line = np.repeat(f_lines, sizes)
    corner_v = resolve(raw_v, np.cumsum(obj.kind == 1)[corner_line], len(V), path, "vertex",
                        corner_line)
    has_vn = raw_vn != 0
    corner_vn = np.full(len(raw_vn), -1, np.int64)
    if has_vn.any():
        corner_vn[has_vn] = resolve(
            raw_vn[has_vn], np.cumsum(obj.kind == 2)[corner_line[has_vn]], len(vn_lines), path,
            "normal", corner_line[has_vn],
        )
    poly, corners = fan_corners(sizes)
    F = corner_v[corners]
    parts, materials = _obj_parts(obj, f_lines, poly)
    return Mesh(
        V, F, path=path, faces_digest=hashlib.sha1(b"\n".join(f_rec)).hexdigest(),
        sha256=obj.sha256,
        polygons=Polygons(sizes, poly, corner_vn, len(vn_lines)),
        extra=ObjExtra(obj.lines, v_lines, vn_lines, crlf=obj.cr),
        parts=parts, materials=materials,
    )


#: The statements that name an OBJ file's parts, most specific first.
_PART_KINDS = ((4, "object"), (5, "group"), (6, "material"))


def _obj_parts(obj: ObjLines, f_lines: np.ndarray, poly: np.ndarray
               ) -> tuple[Parts | None, Parts | None]:
    """The file's parts: its objects (``o``) if it names several, else its groups
    (``g``), else its materials (``usemtl``); one of them if the file names only one
    part; None if it names none. And every triangle's material (None without
    ``usemtl``). A face is in the part of the statement above it."""
    found: dict[str, Parts] = {}
    for k, kind in _PART_KINDS:
        lines = obj.numbers(k)
        if not len(lines):
            continue
        words = [ln.split(b"#", 1)[0].split(maxsplit=1) for ln in obj.lines[lines].tolist()]
        named = [w[1].strip().decode("utf-8", errors="replace") if len(w) > 1 else ""
                 for w in words]
        of_polygon = np.searchsorted(lines, f_lines) - 1  # -1: before the first one
        used = np.unique(of_polygon)
        names = tuple(dict.fromkeys(
            ["" if i < 0 else named[i] for i in used.tolist()]))
        number = {n: i for i, n in enumerate(names)}
        of_statement = np.array([number.get(n, -1) for n in named] + [number.get("", -1)],
                                np.int64)
        found[kind] = Parts(names, of_statement[of_polygon][poly], kind)
    several = [p for p in found.values() if len(p.names) > 1]
    parts = several[0] if several else next(iter(found.values()), None)
    return parts, found.get("material")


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
    obj = split_obj(path)
    if obj.sha256 != sha256:
        return None
    parts, materials = _obj_parts(obj, obj.numbers(3), layout["polygon_of_triangle"])
    return Mesh(
        V, F, path=path, sha256=obj.sha256,
        polygons=Polygons(layout["polygon_sizes"], layout["polygon_of_triangle"],
                          layout["corner_vn"], len(obj.numbers(2))),
        extra=ObjExtra(obj.lines, obj.numbers(1), obj.numbers(2), crlf=obj.cr),
        parts=parts, materials=materials,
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
    obj = split_obj(path)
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
    return record_floats(obj.records(1), path, "vertex", v_lines)



def obj_poses(path: Path, reference: Mesh) -> tuple[list[str], FileSequenceFrames]:
    """One pose, named after the file: ``([stem], (1, n, 3) frames)``, checked now and
    read again when its frame is asked for (a sequence of OBJs is not held in memory)."""
    read_obj_pose(path, reference)
    return [Path(path).stem], FileSequenceFrames(
        [Path(path)], len(reference.V), lambda p: read_obj_pose(p, reference))



def obj_facts(path: str | os.PathLike, object: str | None = None) -> list[str]:
    """Phrases on what an OBJ file holds beside the mesh :func:`read_obj` reads (for
    ``deftransfer inspect``): its polygons, normals, UVs and material libraries.

    Raises
    ------
    MeshError
        The file cannot be read as a mesh.
    """
    mesh = read_obj(path)
    sizes = mesh.polygon_sizes
    polygons = f"{len(sizes)} polygons"
    if mesh.has_polygons:
        polygons += f" ({int((sizes == 4).sum())} quads, {int((sizes > 4).sum())} with more " \
                    "corners, fan-triangulated)"
    surface = obj_surface(mesh)
    facts = [f"Wavefront OBJ: {polygons}, {mesh.n_normals} normals, {len(surface.uv)} UVs",
             "no up axis or units (OBJ states none; read as written)"]
    for lib in surface.material_libraries:
        facts.append(f"material library {lib.name}" + ("" if lib.is_file() else " (missing)"))
    return facts

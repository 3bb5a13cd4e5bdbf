"""glb files out: the mesh with one morph target per pose.

Written here rather than with pygltflib or trimesh: a glb is a JSON chunk and
a binary chunk, and the writer needs only numpy (pygltflib would add a
dependency for the JSON bookkeeping; trimesh's exporter has no morph targets).
What is written:

* the target mesh: positions, normals (the OBJ's own normal layout where it has
  ``vn`` records, else smooth vertex normals) and UVs, one primitive per
  material with the material's base colour (``Kd``, ``d``) from its ``.mtl``;
* one morph target per pose (POSITION and NORMAL deltas), named after the pose
  in ``mesh.extras.targetNames`` (the convention Blender, three.js and Babylon
  read); a delta is a sparse accessor (only the vertices that move) when that is
  smaller, as for blendshapes that leave most of a face at rest;
* for a sequence, an animation of the weights: pose ``i`` has weight 1 from
  time ``i / fps`` on (STEP interpolation), so any viewer plays it;
* the OBJ vertex of every glTF vertex as an application-specific attribute
  ``_OBJ_VERTEX`` (float, exact below 2**24 vertices): glTF splits a vertex at
  UV and normal seams, and this lets the reader give the poses back in the OBJ's
  vertex order.

A result for a glb target is written into that glb's own document instead
(:mod:`.template`).
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from typing import BinaryIO

import numpy as np

from ... import __version__
from ...geometry import fan_corners, recomputed_normals, vertex_normals
from ...mesh import Mesh, PoseHeader, PoseSet, Surface
from ..sinks import Counter, NewFile, Sink, aborted, written_files
from .chunks import (
    ARRAY_BUFFER,
    COPY_BYTES,
    ELEMENT_ARRAY_BUFFER,
    Chunks,
    glb_head,
    scratch,
    unit,
    weights_animation,
)
from .scene import VERTEX_ATTRIBUTE
from .template import TemplateSink, glb_template


def _gl_vertices(mesh: Mesh, corner_uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """glTF vertices (one per distinct OBJ vertex, UV and normal at a corner).

    Returns the (v, vt, vn) index rows of the glTF vertices, (g, 3), sorted by OBJ
    vertex (so a mesh without seams keeps its vertex order), and the glTF vertex of
    every corner, (c,). OBJ vertices that no face uses are kept too.
    """
    _, tri_corners = fan_corners(mesh.polygon_sizes)
    corner_v = np.empty(int(mesh.polygon_sizes.sum()), np.int64)
    corner_v[tri_corners] = mesh.F
    keys = np.stack([corner_v, corner_uv, mesh.corner_vn], axis=1)
    unused = np.setdiff1d(np.arange(len(mesh.V)), corner_v)
    spare = np.stack([unused, np.full(len(unused), -1), np.full(len(unused), -1)], axis=1)
    rows = np.vstack([keys, spare])
    # One int64 per row, ordered as the rows are lexicographically (v, then vt, then vn):
    # np.unique on it is ten times faster than on rows (axis=0).
    radix = rows.max(axis=0) + 2
    if float(np.prod(radix.astype(float))) < 2.0**62:
        key = ((rows[:, 0] + 1) * radix[1] + rows[:, 1] + 1) * radix[2] + rows[:, 2] + 1
        _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
        unique_rows = rows[first]
    else:  # pragma: no cover - more than 2**62 combinations
        unique_rows, inverse = np.unique(rows, axis=0, return_inverse=True)
    return unique_rows, inverse.reshape(-1)[: len(keys)]


def _gl_normals(mesh: Mesh, V: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Unit normals of the glTF vertices for positions V: the file's where it has them."""
    has_vn = rows[:, 2] >= 0
    if has_vn.all():
        return unit(recomputed_normals(mesh, V)[rows[:, 2]])
    N = vertex_normals(V, mesh.F, unit=False)[rows[:, 0]]
    if has_vn.any():
        N[has_vn] = recomputed_normals(mesh, V)[rows[has_vn, 2]]
    return unit(N)


def _materials(surface: Surface) -> list[dict]:
    """The glTF materials of the mesh's: names and base colours."""
    out = []
    for name, color in zip(surface.material_names, surface.material_colors, strict=True):
        rgba = [round(float(x), 6) for x in color]
        material = {"name": name, "pbrMetallicRoughness": {
            "baseColorFactor": rgba, "metallicFactor": 0.0, "roughnessFactor": 0.9}}
        if rgba[3] < 1:
            material["alphaMode"] = "BLEND"
        out.append(material)
    return out


class _GlbSink:
    """The glb of poses written as they come (:mod:`deftransfer.io.sinks`): the rest
    mesh's accessors first, then each pose's morph target, their bytes streamed to a
    scratch file beside the result; on ``close`` the indices and the animation, then
    the file: header, JSON, and the binary chunk copied from the scratch file."""

    def __init__(self, fh: BinaryIO, name: str, header: PoseHeader) -> None:
        self.fh, self.name, self.header = fh, name, header
        self.count = Counter(header)
        self.surface = header.mesh.surface
        self.rows, self.corner_gl = _gl_vertices(header.mesh, self.surface.corner_uv)
        self.part = scratch(fh)
        self.chunks = Chunks(self.part)
        self.V0 = header.mesh.V[self.rows[:, 0]].astype(np.float32)
        self.N0 = _gl_normals(header.mesh, header.mesh.V, self.rows).astype(np.float32)
        self.attributes = _rest_attributes(self.chunks, self.surface, self.rows, self.V0,
                                           self.N0, n=len(header.mesh.V))
        self.targets: list[dict] = []

    def write(self, V: np.ndarray, names: tuple[str, ...], comments: tuple[str, ...]) -> None:
        self.count.add(V)
        mesh, rows = self.header.mesh, self.rows
        for Vk in V:
            dV = Vk[rows[:, 0]].astype(np.float32) - self.V0
            dN = _gl_normals(mesh, Vk, rows).astype(np.float32) - self.N0
            # Sparse where a pose leaves vertices exactly at rest (blendshapes, `still`).
            self.targets.append({
                "POSITION": self.chunks.accessor(dV, "VEC3", target=ARRAY_BUFFER,
                                                 bounds=True, sparse=True),
                "NORMAL": self.chunks.accessor(dN, "VEC3", target=ARRAY_BUFFER,
                                               sparse=True)})

    def close(self) -> list[tuple[str, int]]:
        self.count.check()
        primitives = _primitives(self.chunks, self.header.mesh, self.surface, self.corner_gl,
                                 self.attributes, self.targets)
        doc = _document(self.header, self.surface, primitives)
        if self.header.fps is not None and len(self.header.names):
            doc["animations"] = [weights_animation(self.chunks, len(self.header.names),
                                                    self.header.fps, node=0)]
        doc["buffers"] = [{"byteLength": self.chunks.length}]
        doc["bufferViews"] = self.chunks.views
        doc["accessors"] = self.chunks.accessors
        head = glb_head(doc, self.chunks.length)
        total = len(head) + self.chunks.length
        self.fh.write(head)
        self.part.seek(0)
        shutil.copyfileobj(self.part, self.fh, COPY_BYTES)
        self.part.close()
        self.fh.close()
        return [(self.name, total)]

    def abort(self) -> None:
        aborted(self.part)
        aborted(self.fh)



def _rest_attributes(chunks: Chunks, surface: Surface, rows: np.ndarray, V0: np.ndarray,
                     N0: np.ndarray, *, n: int) -> dict[str, int]:
    """The rest mesh's vertex attributes (positions, normals, UVs, OBJ vertex)."""
    attributes = {
        "POSITION": chunks.accessor(V0, "VEC3", target=ARRAY_BUFFER, bounds=True),
        "NORMAL": chunks.accessor(N0, "VEC3", target=ARRAY_BUFFER),
    }
    if (rows[:, 1] >= 0).any():
        uv = np.zeros((len(rows), 2))
        has = rows[:, 1] >= 0
        uv[has] = surface.uv[rows[has, 1]]
        uv[:, 1] = 1.0 - uv[:, 1]  # OBJ's v runs up from the bottom, glTF's down from the top
        attributes["TEXCOORD_0"] = chunks.accessor(uv, "VEC2", target=ARRAY_BUFFER)
    if n <= 2**24:  # float32 holds every index exactly; else match by position
        attributes[VERTEX_ATTRIBUTE] = chunks.accessor(
            rows[:, 0].astype(np.float32), "SCALAR", target=ARRAY_BUFFER)
    return attributes


def _primitives(chunks: Chunks, mesh: Mesh, surface: Surface, corner_gl: np.ndarray,
                attributes: dict[str, int], targets: list[dict]) -> list[dict]:
    """One primitive per material, its triangles' indices written now."""
    _, tri_corners = fan_corners(mesh.polygon_sizes)
    triangles = corner_gl[tri_corners].astype(np.uint32)
    material_of = surface.polygon_material[mesh.polygon_of_triangle]
    primitives = []
    for m in np.unique(material_of):
        prim = {"attributes": attributes, "mode": 4, "targets": targets,
                "indices": chunks.accessor(triangles[material_of == m].ravel(), "SCALAR",
                                           target=ELEMENT_ARRAY_BUFFER)}
        if m >= 0:
            prim["material"] = int(m)
        primitives.append(prim)
    return primitives


def _document(header: PoseHeader, surface: Surface, primitives: list[dict]) -> dict:
    """The glTF document but for its animation and buffers."""
    mesh = header.mesh
    name = mesh.path.stem if mesh.path else "mesh"
    doc: dict = {
        "asset": {"version": "2.0", "generator": f"deftransfer {__version__}"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"name": name, "mesh": 0}],
        "meshes": [{"name": name, "primitives": primitives,
                    "weights": [0.0] * len(header.names),
                    "extras": {"targetNames": list(header.names)}}],
    }
    if surface.material_names:
        doc["materials"] = _materials(surface)
    return doc



def glb_sink(new_file: NewFile, header: PoseHeader) -> Sink:
    """The streaming writer of ``<name>.glb``: the mesh with a morph target per pose
    (:func:`glb_bytes`); for a target read from a glb, :func:`glb_template_bytes` of its
    :func:`glb_template`.

    With ``header.fps`` set, the poses are frames of a sequence and get a weights
    animation at that rate; with ``fps=None`` they are independent shapes
    (blendshapes) and get none.
    """
    name = f"{header.name}.glb"
    template = glb_template(header.mesh)
    if template is not None:
        return TemplateSink(new_file(name), name, header, template)
    return _GlbSink(new_file(name), name, header)


def _plain_sink(new_file: NewFile, header: PoseHeader) -> Sink:
    name = f"{header.name}.glb"
    return _GlbSink(new_file(name), name, header)


def glb_bytes(poses: PoseSet) -> bytes:
    """The ``.glb`` file of ``poses``: the mesh with a morph target per pose (see
    :class:`_GlbSink`), whatever file the mesh was read from."""
    return dict(written_files(_plain_sink, poses))[f"{poses.name}.glb"]


def glb_files(poses: PoseSet) -> Iterator[tuple[str, bytes]]:
    """``<name>.glb``: the writer of the ``glb`` format (see :func:`glb_sink`)."""
    return written_files(glb_sink, poses)


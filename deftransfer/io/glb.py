"""Binary glTF 2.0 (``.glb``): meshes and poses in, the target with one morph target per
pose out.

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

The readers take a glb (ours, or one exported by Blender) as a mesh
(:func:`read_glb`: a source or target reference) and its morph targets as poses
(:func:`glb_poses`), in the scene (world) frame: node transforms are composed down the
scene's hierarchy (:func:`node_world_matrices`). glTF vertices are welded back into
mesh vertices through ``_OBJ_VERTEX`` or, without it, by exact rest position and morph
deltas; poses are matched to an OBJ reference by rest position. A result for a glb
target is written into that glb's own document (:func:`glb_template`,
:func:`glb_template_bytes`). docs/formats.md ("glb as a mesh") states the rules.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import shutil
import struct
import tempfile
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import BinaryIO

import numpy as np

from .. import __version__
from ..errors import DeftransferError, DeftransferWarning, MeshError, PoseError
from ..geometry import vertex_normals
from ..mesh import Mesh, PoseHeader, PoseSet
from .files import read_bytes
from .frames import Frames
from .mtl import DEFAULT_COLOR, read_mtl
from .obj import ObjSurface, fan_corners, obj_surface, recomputed_normals
from .sinks import Counter, NewFile, Sink, aborted, written_files

_MAGIC = b"glTF"
_JSON, _BIN = 0x4E4F534A, 0x004E4942
_FLOAT, _UINT = 5126, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
_DTYPES = {5120: "i1", 5121: "u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}

#: The custom attribute that records the OBJ vertex of every glTF vertex.
VERTEX_ATTRIBUTE = "_OBJ_VERTEX"

#: Rest positions closer than this (relative to the mesh's bounding-box diagonal)
#: are the same vertex when a glb without ``_OBJ_VERTEX`` is matched to an OBJ.
MATCH_TOLERANCE = 1e-5


# --------------------------------------------------------------------------------------
# Writing


class _Chunks:
    """The binary chunk, its buffer views and accessors, built up one array at a time:
    the bytes go to ``out`` as they come (a scratch file: see :class:`_GlbSink`)."""

    def __init__(self, out: BinaryIO) -> None:
        self.out = out
        self.length = 0
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def view(self, data: np.ndarray, target: int | None = None) -> int:
        return self.view_of([data], data.nbytes, target)

    def view_of(self, blocks: Iterable[np.ndarray], nbytes: int,
                target: int | None = None) -> int:
        """A buffer view of ``nbytes`` bytes written a block at a time."""
        view = {"buffer": 0, "byteOffset": self.length, "byteLength": nbytes}
        if target is not None:
            view["target"] = target
        for block in blocks:
            self.out.write(block.tobytes())
        self.length += nbytes  # 4-byte elements: every view stays aligned
        self.views.append(view)
        return len(self.views) - 1

    def accessor(self, X: np.ndarray, kind: str, *, target: int | None = None,
                 bounds: bool = False, sparse: bool = False) -> int:
        """An accessor of the rows of X; with ``sparse``, only its non-zero rows are
        stored (a sparse accessor) when that is smaller, none at all when there are none."""
        data = np.ascontiguousarray(X, "<u4" if X.dtype.kind in "iu" else "<f4")
        flat = data.reshape(len(data), -1)
        acc: dict = {"componentType": _UINT if data.dtype.kind == "u" else _FLOAT,
                     "count": len(data), "type": kind}
        moved = np.flatnonzero((flat != 0).any(axis=1)) if sparse else None
        if moved is not None and len(moved) * (4 + flat.shape[1] * 4) < data.nbytes:
            if len(moved):  # none: an accessor without data is all zeros
                acc["sparse"] = {
                    "count": len(moved),
                    "indices": {"bufferView": self.view(moved.astype("<u4")),
                                "componentType": _UINT},
                    "values": {"bufferView": self.view(np.ascontiguousarray(flat[moved]))},
                }
        else:
            acc["bufferView"] = self.view(data, target)
        if bounds:
            acc["min"] = flat.min(0).tolist()
            acc["max"] = flat.max(0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1


def _unit(N: np.ndarray) -> np.ndarray:
    """Rows of N scaled to length 1; zero rows (degenerate corners) point along +z."""
    length = np.linalg.norm(N, axis=1, keepdims=True)
    out = np.divide(N, length, out=np.zeros_like(N), where=length > 0)
    out[length[:, 0] == 0] = (0.0, 0.0, 1.0)
    return out


def _gl_vertices(mesh: Mesh, corner_vt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """glTF vertices (one per distinct OBJ vertex, UV and normal at a corner).

    Returns the (v, vt, vn) index rows of the glTF vertices, (g, 3), sorted by OBJ
    vertex (so a mesh without seams keeps its vertex order), and the glTF vertex of
    every corner, (c,). OBJ vertices that no face uses are kept too.
    """
    _, tri_corners = fan_corners(mesh.polygon_sizes)
    corner_v = np.empty(int(mesh.polygon_sizes.sum()), np.int64)
    corner_v[tri_corners] = mesh.F
    keys = np.stack([corner_v, corner_vt, mesh.corner_vn], axis=1)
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
        return _unit(recomputed_normals(mesh, V)[rows[:, 2]])
    N = vertex_normals(V, mesh.F, unit=False)[rows[:, 0]]
    if has_vn.any():
        N[has_vn] = recomputed_normals(mesh, V)[rows[has_vn, 2]]
    return _unit(N)


def _materials(mesh: Mesh, names: tuple[str, ...], libraries) -> list[dict]:
    colors: dict[str, np.ndarray] = {}
    for lib in libraries:
        if not lib.is_file():
            warnings.warn(f"{lib}: material library not found; the glb's materials get a "
                          "default colour", DeftransferWarning, stacklevel=4)
            continue
        colors.update(read_mtl(lib))
    out = []
    for name in names:
        rgba = [round(float(x), 6) for x in colors.get(name, DEFAULT_COLOR)]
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
        self.surface = obj_surface(header.mesh)
        self.rows, self.corner_gl = _gl_vertices(header.mesh, self.surface.corner_vt)
        self.part = _scratch(fh)
        self.chunks = _Chunks(self.part)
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
                "POSITION": self.chunks.accessor(dV, "VEC3", target=_ARRAY_BUFFER,
                                                 bounds=True, sparse=True),
                "NORMAL": self.chunks.accessor(dN, "VEC3", target=_ARRAY_BUFFER,
                                               sparse=True)})

    def close(self) -> list[tuple[str, int]]:
        self.count.check()
        primitives = _primitives(self.chunks, self.header.mesh, self.surface, self.corner_gl,
                                 self.attributes, self.targets)
        doc = _document(self.header, self.surface, primitives)
        if self.header.fps is not None and len(self.header.names):
            doc["animations"] = [_weights_animation(self.chunks, len(self.header.names),
                                                    self.header.fps, node=0)]
        doc["buffers"] = [{"byteLength": self.chunks.length}]
        doc["bufferViews"] = self.chunks.views
        doc["accessors"] = self.chunks.accessors
        head = _glb_head(doc, self.chunks.length)
        total = len(head) + self.chunks.length
        self.fh.write(head)
        self.part.seek(0)
        shutil.copyfileobj(self.part, self.fh, _COPY_BYTES)
        self.part.close()
        self.fh.close()
        return [(self.name, total)]

    def abort(self) -> None:
        aborted(self.part)
        aborted(self.fh)


#: Bytes copied at a time from the scratch file into the glb.
_COPY_BYTES = 1 << 22


def _scratch(fh: BinaryIO) -> BinaryIO:
    """A scratch file for the binary chunk: the staged file's own (in its staging folder,
    written as it is: see :meth:`~deftransfer.io.atomic.StagedFile.scratch`), beside ``fh``
    when it is another file on disk (removed when closed), else in memory."""
    scratch = getattr(fh, "scratch", None)
    if callable(scratch):
        return scratch()
    where = getattr(fh, "name", None)
    if isinstance(where, (str, Path)):
        return tempfile.TemporaryFile(dir=os.path.dirname(os.path.abspath(where)),
                                      prefix=".glb-part-")
    return io.BytesIO()


def _rest_attributes(chunks: _Chunks, surface: ObjSurface, rows: np.ndarray, V0: np.ndarray,
                     N0: np.ndarray, *, n: int) -> dict[str, int]:
    """The rest mesh's vertex attributes (positions, normals, UVs, OBJ vertex)."""
    attributes = {
        "POSITION": chunks.accessor(V0, "VEC3", target=_ARRAY_BUFFER, bounds=True),
        "NORMAL": chunks.accessor(N0, "VEC3", target=_ARRAY_BUFFER),
    }
    if (rows[:, 1] >= 0).any():
        uv = np.zeros((len(rows), 2))
        has = rows[:, 1] >= 0
        uv[has] = surface.uv[rows[has, 1]]
        uv[:, 1] = 1.0 - uv[:, 1]  # OBJ's v runs up from the bottom, glTF's down from the top
        attributes["TEXCOORD_0"] = chunks.accessor(uv, "VEC2", target=_ARRAY_BUFFER)
    if n <= 2**24:  # float32 holds every index exactly; else match by position
        attributes[VERTEX_ATTRIBUTE] = chunks.accessor(
            rows[:, 0].astype(np.float32), "SCALAR", target=_ARRAY_BUFFER)
    return attributes


def _primitives(chunks: _Chunks, mesh: Mesh, surface: ObjSurface, corner_gl: np.ndarray,
                attributes: dict[str, int], targets: list[dict]) -> list[dict]:
    """One primitive per material, its triangles' indices written now."""
    _, tri_corners = fan_corners(mesh.polygon_sizes)
    triangles = corner_gl[tri_corners].astype(np.uint32)
    material_of = surface.polygon_material[mesh.polygon_of_triangle]
    primitives = []
    for m in np.unique(material_of):
        prim = {"attributes": attributes, "mode": 4, "targets": targets,
                "indices": chunks.accessor(triangles[material_of == m].ravel(), "SCALAR",
                                           target=_ELEMENT_ARRAY_BUFFER)}
        if m >= 0:
            prim["material"] = int(m)
        primitives.append(prim)
    return primitives


def _document(header: PoseHeader, surface: ObjSurface, primitives: list[dict]) -> dict:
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
        doc["materials"] = _materials(mesh, surface.material_names,
                                      surface.material_libraries)
    return doc


def _weights_animation(chunks: _Chunks, P: int, fps: float, *, node: int) -> dict:
    """The animation of a sequence: pose ``i`` alone (weight 1) from time ``i / fps`` on
    (STEP), the (P, P) identity of its weights written a block of rows at a time."""
    times = np.arange(P, dtype=np.float32) / np.float32(fps)
    rows = max(1, _COPY_BYTES // (4 * P))
    blocks = (np.eye(min(rows, P - i), P, i, dtype=np.float32) for i in range(0, P, rows))
    inputs = chunks.accessor(times, "SCALAR", bounds=True)
    view = chunks.view_of(blocks, 4 * P * P)
    chunks.accessors.append({"componentType": _FLOAT, "count": P * P, "type": "SCALAR",
                             "bufferView": view})
    return {
        "name": "poses",
        "samplers": [{"input": inputs, "output": len(chunks.accessors) - 1,
                      "interpolation": "STEP"}],
        "channels": [{"sampler": 0, "target": {"node": node, "path": "weights"}}],
    }


def _glb_head(doc: dict, length: int) -> bytes:
    """The start of a glb file: its header, the JSON chunk of ``doc``, and the header of
    a binary chunk of ``length`` bytes (which follow)."""
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    total = 12 + 8 + len(text) + 8 + length
    return b"".join([_MAGIC, struct.pack("<II", 2, total), struct.pack("<II", len(text), _JSON),
                     text, struct.pack("<II", length, _BIN)])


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
        return _TemplateSink(new_file(name), name, header, template)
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


# --------------------------------------------------------------------------------------
# Reading


def glb_chunks(data: bytes, path: Path,
               error: type[DeftransferError] = PoseError) -> tuple[dict, bytes]:
    """The JSON document and the binary chunk of the glb file ``data`` (read from ``path``).

    Raises
    ------
    PoseError
        (or ``error``) Not a glb, another glTF version, invalid JSON, or truncated.
    """
    if len(data) < 20 or data[:4] != _MAGIC:
        raise error(f"{path}: not a binary glTF file (.glb); export it as glb")
    version, total = struct.unpack_from("<II", data, 4)
    if version != 2:
        raise error(f"{path}: glTF version {version}; deftransfer reads glTF 2.0")
    doc, binary, at = None, b"", 12
    while at + 8 <= min(total, len(data)):
        size, kind = struct.unpack_from("<II", data, at)
        body = data[at + 8 : at + 8 + size]
        if len(body) != size:
            break
        if kind == _JSON and doc is None:
            try:
                doc = json.loads(body)
            except (ValueError, UnicodeDecodeError) as err:
                raise error(f"{path}: its JSON chunk is not valid JSON ({err})") from err
        elif kind == _BIN and not binary:
            binary = body
        at += 8 + size
    if not isinstance(doc, dict) or total > len(data):
        raise error(f"{path}: truncated or damaged glb; export it again")
    return doc, binary


def _view_rows(doc: dict, binary: bytes, view_index: int, offset: int, dtype: np.dtype,
               count: int, width: int) -> np.ndarray:
    """``count`` rows of ``width`` ``dtype`` values from a buffer view (strided or not)."""
    view = doc["bufferViews"][view_index]
    if view.get("buffer", 0) != 0:
        raise KeyError("an external buffer")
    start = int(view.get("byteOffset", 0)) + int(offset)
    row = dtype.itemsize * width
    stride = int(view.get("byteStride", 0)) or row
    if count == 0:
        return np.zeros((0, width))
    raw = np.frombuffer(binary, np.uint8, count=(count - 1) * stride + row, offset=start)
    rows = np.lib.stride_tricks.as_strided(raw, (count, row), (stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(count, width).astype(np.float64)


def glb_accessor(doc: dict, binary: bytes, index: int, path: Path | None,
                 error: type[DeftransferError] = PoseError) -> np.ndarray:
    """Accessor ``index`` of a glb's :func:`glb_chunks` as a float64 (count, components)
    array (sparse ones too).

    Raises
    ------
    PoseError
        (or ``error``) An accessor this reader cannot decode (external, compressed or out of range).
    """
    try:
        acc = doc["accessors"][index]
        width = _COMPONENTS[acc["type"]]
        dtype = np.dtype(_DTYPES[acc["componentType"]])
        count = int(acc["count"])
        if acc.get("normalized"):
            raise KeyError("normalized integers")
        if not 0 <= count * width <= len(binary):  # no real mesh stores fewer bytes
            raise ValueError(f"{count} elements, more than the file holds")
        out = np.zeros((count, width))
        if "bufferView" in acc:
            out[:] = _view_rows(doc, binary, acc["bufferView"], acc.get("byteOffset", 0),
                                dtype, count, width)
        sparse = acc.get("sparse")
        if sparse:
            k = int(sparse["count"])
            idx, val = sparse["indices"], sparse["values"]
            rows = _view_rows(doc, binary, idx["bufferView"], idx.get("byteOffset", 0),
                              np.dtype(_DTYPES[idx["componentType"]]), k, 1)
            out[rows[:, 0].astype(np.int64)] = _view_rows(
                doc, binary, val["bufferView"], val.get("byteOffset", 0), dtype, k, width)
        return out
    except (KeyError, IndexError, TypeError, ValueError) as err:
        raise error(f"{path}: accessor {index} cannot be read ({err}); export the glb "
                        "with plain float positions (no compression or quantization)") from err




# --------------------------------------------------------------------------------------
# Reading: the scene's node transforms, the one mesh read, its welded vertices


def node_matrix(node: dict) -> np.ndarray:
    """The local transform of a glTF node, (4, 4): its ``matrix`` (stored column-major)
    or ``translation`` T, ``rotation`` R (unit quaternion x, y, z, w) and ``scale`` S as T R S.

    Examples
    --------
    >>> M = node_matrix({"rotation": [0, 0, 0.7071068, 0.7071068], "scale": [2, 2, 2]})
    >>> (M[:3, :3].round(6) + 0.0).tolist()  # 90 degrees about z, times 2
    [[0.0, -2.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 2.0]]
    """
    if "matrix" in node:
        M = np.asarray(node["matrix"], np.float64)
        if M.shape != (16,):
            raise ValueError(f"a node matrix has {M.size} numbers, not 16")
        return M.reshape(4, 4).T
    t = np.asarray(node.get("translation", (0.0, 0.0, 0.0)), np.float64).reshape(3)
    q = np.asarray(node.get("rotation", (0.0, 0.0, 0.0, 1.0)), np.float64).reshape(4)
    s = np.asarray(node.get("scale", (1.0, 1.0, 1.0)), np.float64).reshape(3)
    norm = float(np.linalg.norm(q))
    x, y, z, w = q / norm if norm > 0 else (0.0, 0.0, 0.0, 1.0)
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    M = np.eye(4)
    M[:3, :3] = R * s  # R @ diag(s)
    M[:3, 3] = t
    return M


def node_world_matrices(doc: dict) -> dict[int, np.ndarray]:
    """The world transform, (4, 4), of every node of a glb's scene, by node index.

    A node's world transform is its parent's times its own (:func:`node_matrix`),
    from the roots of the document's ``scene`` (the first scene when it names none;
    without scenes, every node that is nobody's child is a root).

    Raises
    ------
    ValueError, KeyError, IndexError, TypeError
        A malformed node, or a node reached twice (a cycle or a shared child).
    """
    nodes = doc.get("nodes", [])
    scenes = doc.get("scenes")
    if scenes:
        roots = scenes[int(doc.get("scene", 0))].get("nodes", [])
    else:
        children = {int(c) for n in nodes for c in n.get("children", [])}
        roots = [i for i in range(len(nodes)) if i not in children]
    world: dict[int, np.ndarray] = {}
    stack = [(int(r), np.eye(4)) for r in roots]
    while stack:  # one step per node, not per vertex
        i, parent = stack.pop()
        if i in world or i < 0:
            raise ValueError(f"node {i} is reached twice (a cycle or a shared child)")
        world[i] = parent @ node_matrix(nodes[i])
        stack.extend((int(c), world[i]) for c in nodes[i].get("children", []))
    return world


def world_positions(M: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Points X (..., 3) mapped by the affine (4, 4) transform M."""
    return X @ M[:3, :3].T + M[:3, 3]


@dataclasses.dataclass(frozen=True, eq=False)
class _Instance:
    """The one mesh of a glb that is read, as stored (in its node's local frame)."""

    node: int | None  # the node that places it (None: a mesh no node uses)
    mesh: int
    matrix: np.ndarray  # (4, 4) local -> scene (world) frame
    local: np.ndarray  # (g, 3) rest positions of the glTF vertices, as stored
    triangles: np.ndarray  # (t, 3) glTF vertex indices
    deltas: np.ndarray  # (P, g, 3) morph target POSITION deltas (P may be 0)
    ids: np.ndarray | None  # (g,) the _OBJ_VERTEX attribute, when every primitive has it
    #: (POSITION accessor, first glTF vertex, vertex count, primitives that use it)
    blocks: tuple[tuple[int, int, int, tuple[int, ...]], ...]
    names: list[str] | None  # extras.targetNames


def _morphing(mesh: dict) -> bool:
    prims = mesh.get("primitives") if isinstance(mesh, dict) else None
    return bool(prims) and all(isinstance(p, dict) and p.get("targets") for p in prims)


def _mesh_node(doc: dict, binary: bytes, path: Path, error: type[DeftransferError], *,
               morphs: bool) -> tuple[int | None, int, np.ndarray]:
    """(node, mesh, world matrix) of the mesh a glb is read as (see docs/formats.md):
    the scene's only mesh node; among several, the only one with morph targets."""
    meshes = doc.get("meshes", [])
    nodes = doc.get("nodes", [])
    world = node_world_matrices(doc)
    found = [(i, int(nodes[i]["mesh"]), world[i]) for i in sorted(world) if "mesh" in nodes[i]]
    if not found and not any("mesh" in n for n in nodes):  # meshes that no node places
        found = [(None, k, np.eye(4)) for k in range(len(meshes))]
    for k, (node, m, M) in enumerate(found):
        if node is not None and "skin" in nodes[node]:
            # glTF ignores a skinned mesh node's transform: its bind pose is its first
            # joint's world transform times that joint's inverse bind matrix.
            skin = doc["skins"][int(nodes[node]["skin"])]
            M = world[int(skin["joints"][0])]
            if "inverseBindMatrices" in skin:
                ibm = glb_accessor(doc, binary, skin["inverseBindMatrices"],
                                   path, error)
                M = M @ ibm[0].reshape(4, 4).T
            found[k] = (node, m, M)
    morphing = [f for f in found if _morphing(meshes[f[1]])]
    if morphs and not morphing:
        raise error(f"{path}: has no mesh with morph targets (shape keys); export the "
                    "poses as shape keys")
    chosen = morphing if morphs or len(found) > 1 else found
    if len(chosen) == 1:
        return chosen[0]
    if not found:
        raise error(f"{path}: has no mesh in its scene; export the mesh as glb")
    names = ", ".join(repr(meshes[m].get("name") or f"mesh {m}") for _, m, _ in
                      (chosen or found)[:5])
    what = "with morph targets" if chosen else "and none has morph targets"
    raise error(f"{path}: its scene has {len(chosen or found)} meshes {what} ({names}); "
                "deftransfer reads one mesh: export only that object (Blender: glTF export, "
                "Include > Selected Objects)")


def _triangles(idx: np.ndarray, mode: int) -> np.ndarray:
    """The triangles, (t, 3), of a primitive's vertex indices in glTF ``mode`` 4, 5 or 6."""
    if mode == 4:
        return idx[: len(idx) - len(idx) % 3].reshape(-1, 3)
    i = np.arange(max(len(idx) - 2, 0))
    if mode == 5:  # a strip: every other triangle turned to keep the winding
        odd = i % 2 == 1
        a, b = np.where(odd, idx[i + 1], idx[i]), np.where(odd, idx[i], idx[i + 1])
        return np.stack([a, b, idx[i + 2]], axis=1)
    if mode == 6:  # a fan
        return np.stack([np.full(len(i), idx[0] if len(idx) else 0), idx[i + 1], idx[i + 2]],
                        axis=1)
    raise ValueError(f"primitive mode {mode}")


def _read_instance(doc: dict, binary: bytes, path: Path, error: type[DeftransferError], *,
                   morphs: bool) -> _Instance:
    """The mesh a glb is read as, with its primitives' vertices one after another.

    Primitives that share their POSITION accessor share their vertices (read once);
    points and lines add no triangles.
    """
    try:
        node, m, M = _mesh_node(doc, binary, path, error, morphs=morphs)
        mesh = doc["meshes"][m]
        prims = mesh["primitives"]
        P = len(prims[0].get("targets") or [])
        if any(len(p.get("targets") or []) != P for p in prims):
            raise error(f"{path}: its primitives have different numbers of morph targets")
        blocks: dict[int, list] = {}
        local, ids, deltas, triangles = [], [], [], []
        start = 0
        for k, prim in enumerate(prims):
            attrs = prim["attributes"]
            pos = int(attrs["POSITION"])
            if pos not in blocks:
                X = glb_accessor(doc, binary, pos, path, error)
                blocks[pos] = [pos, start, len(X), [k]]
                start += len(X)
                local.append(X)
                if VERTEX_ATTRIBUTE in attrs:
                    ids.append(glb_accessor(doc, binary, attrs[VERTEX_ATTRIBUTE], path,
                                            error)[:, 0])
                D = np.zeros((P, len(X), 3))
                for j, t in enumerate(prim.get("targets") or []):
                    if "POSITION" in t:
                        D[j] = glb_accessor(doc, binary, t["POSITION"], path, error)
                deltas.append(D)
            else:
                blocks[pos][3].append(k)
            mode = int(prim.get("mode", 4))
            if mode < 4:
                continue
            _, first, count, _ = blocks[pos]
            idx = (glb_accessor(doc, binary, prim["indices"], path, error)[:, 0]
                   if prim.get("indices") is not None else np.arange(count, dtype=float))
            idx = idx.astype(np.int64)
            if len(idx) and (idx.min() < 0 or idx.max() >= count):
                raise ValueError(f"primitive {k} uses vertex {int(idx.max())} of {count}")
            triangles.append(_triangles(idx, mode) + first)
        names = mesh.get("extras", {}).get("targetNames") if isinstance(
            mesh.get("extras"), dict) else None
    except DeftransferError:
        raise
    except (AttributeError, KeyError, TypeError, IndexError, ValueError) as err:
        raise error(f"{path}: its glTF mesh is malformed ({type(err).__name__}: {err}); "
                    "export it again") from err
    if not local:
        raise error(f"{path}: its mesh has no POSITION attribute")
    rest = np.concatenate(local)
    D = np.concatenate(deltas, axis=1)
    if not (np.isfinite(rest).all() and np.isfinite(D).all() and np.isfinite(M).all()):
        raise error(f"{path}: its mesh has coordinates that are not finite; export it again")
    if not (isinstance(names, list) and len(names) == P and all(isinstance(s, str) and s
                                                                for s in names)):
        names = None
    return _Instance(
        node=node, mesh=m, matrix=M, local=rest,
        triangles=np.concatenate(triangles) if triangles else np.zeros((0, 3), np.int64),
        deltas=D, ids=np.concatenate(ids) if len(ids) == len(local) else None,
        blocks=tuple((b[0], b[1], b[2], tuple(b[3])) for b in blocks.values()), names=names)


def _welded(inst: _Instance, path: Path, error: type[DeftransferError]) -> np.ndarray:
    """The mesh vertex of every glTF vertex, (g,): vertices are numbered 0..n-1.

    By ``_OBJ_VERTEX`` when the file has it (deftransfer wrote it: the OBJ's order);
    else glTF vertices that coincide exactly, at rest and in every morph target, are
    one vertex (a glTF exporter splits a vertex at UV and normal seams and between
    primitives), numbered in order of first appearance.
    """
    if inst.ids is not None:
        vertex = np.rint(inst.ids).astype(np.int64)
        n = int(vertex.max(initial=-1)) + 1
        used = np.zeros(n, bool)
        used[vertex[vertex >= 0]] = True
        if vertex.min(initial=0) < 0 or not used.all():
            raise error(f"{path}: its {VERTEX_ATTRIBUTE} attribute does not number the vertices "
                        f"0 to {n - 1}; export the glb again")
        return vertex
    D = inst.deltas
    first, label = _row_groups(inst.local)
    # Only groups whose members morph differently are split by their deltas (rare: a
    # full key of every delta would take 1.4 s for 60,000 vertices and 50 targets).
    same = (D == D[:, first[label]]).all(axis=(0, 2))
    if not same.all():
        split = np.isin(label, label[~same])
        key = np.hstack([inst.local[split], D[:, split].transpose(1, 0, 2).reshape(
            int(split.sum()), -1)])
        label = label.copy()
        label[split] = len(first) + _row_groups(key)[1]
    first, label = _row_groups(label[:, None].astype(np.float64))
    rank = np.empty(len(first), np.int64)
    rank[np.argsort(first)] = np.arange(len(first))  # in order of first appearance
    return rank[label]


def _row_groups(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Groups of equal rows of the finite float array X: the first row of every group
    and the group of every row (np.unique on the rows' bytes, 3x faster than axis=0)."""
    rows = np.ascontiguousarray(X + 0.0)  # + 0.0: -0.0 and 0.0 are the same key
    keys = rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).ravel()
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)


def _first_of(vertex: np.ndarray, n: int) -> np.ndarray:
    """The first glTF vertex of every mesh vertex, (n,)."""
    first = np.full(n, -1)
    first[vertex[::-1]] = np.arange(len(vertex))[::-1]
    return first


def _glb_file(path: str | os.PathLike, error: type[DeftransferError],
              kind: str) -> tuple[Path, bytes, dict, bytes]:
    path = Path(path)
    data = read_bytes(path, error, kind)
    doc, binary = glb_chunks(data, path, error)
    return path, data, doc, binary


def _welded_mesh(doc: dict, binary: bytes, path: Path
                 ) -> tuple[_Instance, np.ndarray, np.ndarray]:
    """The scene's one mesh of a glb (no morph targets read), the mesh vertex of each of
    its glTF vertices (welded) and the mesh vertices' positions in the scene frame:
    what :func:`read_glb` reads and :func:`glb_template` checks against."""
    inst = _read_instance(doc, binary, path, MeshError, morphs=False)
    vertex = _welded(inst, path, MeshError)
    n = int(vertex.max(initial=-1)) + 1
    return inst, vertex, world_positions(inst.matrix, inst.local[_first_of(vertex, n)])


def read_glb(path: str | os.PathLike) -> Mesh:
    """The mesh of a glb file: its scene's one mesh (see :func:`_mesh_node`), welded.

    Positions are in the scene (world) frame: the node transforms down the scene's
    hierarchy are applied (a mirroring one also turns the triangles, as glTF says).
    glTF vertices are welded into mesh vertices (by ``_OBJ_VERTEX`` when deftransfer
    wrote the file, else by exact position and morph deltas); the triangles are the
    primitives' (all materials), in file order.

    Raises
    ------
    MeshError
        Not a glb, damaged, no mesh or several (none of them with morph targets),
        no triangles, or an accessor this reader cannot decode.
    """
    path, data, doc, binary = _glb_file(path, MeshError, "mesh")
    inst, vertex, V = _welded_mesh(doc, binary, path)
    F = vertex[inst.triangles]
    if np.linalg.det(inst.matrix[:3, :3]) < 0:
        # A mirroring transform turns the winding (glTF: clockwise is the front then):
        # the triangles are turned so that they face out in the scene frame.
        F = F[:, [0, 2, 1]]
    if not len(F):
        raise MeshError(f"{path}: its mesh has no triangles; deftransfer needs a surface mesh")
    return Mesh(V, F, path=path, faces_digest=hashlib.sha1(F.astype("<i8").tobytes()).hexdigest(),
                sha256=hashlib.sha256(data).hexdigest())


def reread_glb(path: str | os.PathLike, *, V: np.ndarray, F: np.ndarray, sha256: str,
               layout: dict[str, np.ndarray]) -> Mesh | None:
    """The mesh of a glb read before (V and F from then), if the file is unchanged (else
    None); ``layout`` is unused (a glb's results keep the file's own structure).

    Raises
    ------
    MeshError
        The file cannot be read.
    """
    path = Path(path)
    data = read_bytes(path, MeshError, "mesh")
    digest = hashlib.sha256(data).hexdigest()
    if digest != sha256:
        return None
    return Mesh(V, F, path=path, faces_digest=hashlib.sha1(
        np.asarray(F).astype("<i8").tobytes()).hexdigest(), sha256=digest)


#: Frames a reference may have been written in, tried when a glb does not match it
#: (to name the likely cause): (what, map from the glb's local and scene positions).
_OTHER_FRAMES = (
    ("they match without the node transforms: the reference was written in the "
     "object's local frame; apply the object's transform before exporting the glb or the "
     "reference (Blender: Object > Apply > All Transforms), or use the glb as the reference",
     lambda local, world: local),
    ("they match after glTF's Y-up to Z-up turn (x, -z, y): the reference was written "
     "Z-up; export it Y-up (Blender's OBJ default: Up Y, Forward -Z), or use the glb as "
     "the reference", lambda local, world: world[:, [0, 2, 1]] * [1, -1, 1]),
    ("they match after a Z-up to Y-up turn (x, z, -y): the glb was written Z-up; export "
     "it with +Y Up (Blender's glTF export: Transform > +Y Up, the default)",
     lambda local, world: world[:, [0, 2, 1]] * [1, 1, -1]),
)


def glb_poses(path: Path, reference: Mesh) -> tuple[list[str], Frames]:
    """The morph targets of a glb's mesh as poses of ``reference``.

    The mesh is the scene's one mesh with morph targets; positions are in the scene
    (world) frame (node transforms applied), as :func:`read_glb` reads the rest mesh.
    Returns the target names (``extras.targetNames``, else ``<file>-<k>``) and the
    poses, (P, n, 3) lazy :class:`~deftransfer.io.frames.Frames` (placed a chunk at a
    time from the morph deltas), in the reference's vertex order: through ``_OBJ_VERTEX`` when
    the file has it; else the welded vertices when they are the reference's (the glb
    is the reference), else by rest position.

    Raises
    ------
    PoseError
        Not a glb, no morph targets, or a mesh that does not match the reference (the
        message says in which frames positions were compared and the likely cause).
    """
    path, _, doc, binary = _glb_file(path, PoseError, "glb")
    inst = _read_instance(doc, binary, path, PoseError, morphs=True)
    P = len(inst.deltas)
    n = len(reference.V)
    B = world_positions(inst.matrix, inst.local)
    where = f" ({reference.path.name})" if reference.path else ""
    vertex = None
    if inst.ids is not None:
        vertex = np.rint(inst.ids).astype(np.int64)
        if vertex.min(initial=0) < 0 or vertex.max(initial=0) >= n:
            raise PoseError(f"{path}: its {VERTEX_ATTRIBUTE} refers to vertex "
                            f"{int(vertex.max())}; the source reference{where} has {n}")
    else:
        welded = _welded(inst, path, PoseError)
        if int(welded.max(initial=-1)) + 1 == n and np.array_equal(
                B[_first_of(welded, n)], reference.V):
            vertex = welded  # the reference is this glb's mesh
    diag = float(np.linalg.norm(np.ptp(reference.V, axis=0))) or 1.0
    vertex, far, uncovered = _matched(B, reference.V, diag, vertex)
    if far or uncovered:
        cause = next((why for why, frame in _OTHER_FRAMES
                      if not any(_matched(frame(inst.local, B), reference.V, diag)[1:])),
                     "export the glb from the reference mesh, with its shape keys, or use "
                     "the glb itself as the source reference")
        raise PoseError(
            f"{path}: its rest mesh does not match the source reference{where} ({far} of "
            f"{len(B)} glb vertices are not at a reference vertex, {uncovered} of {n} "
            "reference vertices have no glb vertex; compared the glb's positions in its "
            "scene frame, node transforms applied, with the reference file's); "
            f"{cause}")
    poses = _MorphFrames(inst, _first_of(vertex, n))
    if not poses.all_finite():
        raise PoseError(f"{path}: its morph targets have coordinates that are not finite")
    names = inst.names or [f"{path.stem}-{k + 1:04d}" for k in range(P)]
    return list(names), poses


class _MorphFrames(Frames):
    """The poses of a glb's morph targets, placed in the scene frame a chunk at a time
    (the deltas are read; the (P, n, 3) poses are never all made at once)."""

    def __init__(self, inst: _Instance, first: np.ndarray) -> None:
        super().__init__(len(inst.deltas), len(first))
        self.inst, self.first = inst, first
        self.rest = inst.local[first][None]

    def _read(self, start: int, stop: int) -> np.ndarray:
        return world_positions(self.inst.matrix,
                               self.rest + self.inst.deltas[start:stop, self.first])


def _matched(B: np.ndarray, V_reference: np.ndarray, diag: float,
             vertex: np.ndarray | None = None) -> tuple[np.ndarray, int, int]:
    """The reference vertex of every glTF vertex (nearest by position when ``vertex`` is
    None), how many are farther than MATCH_TOLERANCE of ``diag`` and how many reference
    vertices have none."""
    if vertex is None:
        from scipy.spatial import cKDTree

        _, vertex = cKDTree(V_reference).query(B)
    far = int((np.linalg.norm(B - V_reference[vertex], axis=1) > MATCH_TOLERANCE * diag).sum())
    covered = np.zeros(len(V_reference), bool)
    covered[vertex] = True
    return vertex, far, int((~covered).sum())


# --------------------------------------------------------------------------------------
# Results for a glb target: its own document, with the poses as morph targets


@dataclasses.dataclass(frozen=True, eq=False)
class GlbTemplate:
    """What a result written for a glb target keeps of that glb.

    The whole document (nodes and their transforms, materials, textures, UVs, skins,
    every attribute) and its binary chunk; :func:`glb_template_bytes` replaces only
    the morph targets of the mesh read (:func:`read_glb`) by the poses, and its
    weights animation.

    Attributes
    ----------
    doc : dict
        The glb's JSON document.
    binary : bytes
        Its binary chunk (every buffer view stays valid: new data is appended).
    node : int or None
        The node that places the mesh (the weights animation targets it).
    mesh : int
        The mesh that gets the poses as morph targets.
    matrix : (4, 4) float array
        The node's world transform: results (scene frame) are stored in its local frame.
    local : (g, 3) float array
        The glTF vertices' rest positions, as stored.
    vertex : (g,) int array
        The mesh vertex (welded, :func:`read_glb`'s order) of every glTF vertex.
    blocks : tuple
        ``(POSITION accessor, first glTF vertex, count, primitives)`` of every vertex block.
    """

    doc: dict
    binary: bytes
    node: int | None
    mesh: int
    matrix: np.ndarray
    local: np.ndarray
    vertex: np.ndarray
    blocks: tuple[tuple[int, int, int, tuple[int, ...]], ...]


def glb_template(mesh: Mesh) -> GlbTemplate | None:
    """The :class:`GlbTemplate` of results for ``mesh`` if it was read from a glb (None
    for a mesh of another file or of arrays).

    Raises
    ------
    MeshError
        The glb no longer holds ``mesh`` (changed since it was read), keeps data outside
        the file (external buffers), needs an extension to be read, or its mesh's node
        transform cannot be inverted.
    """
    path = mesh.path
    if path is None or mesh.layout is not None or Path(path).suffix.lower() != ".glb":
        return None
    path, _, doc, binary = _glb_file(path, MeshError, "mesh")
    inst, vertex, V = _welded_mesh(doc, binary, path)
    if V.shape != mesh.V.shape or not np.array_equal(V, mesh.V):
        raise MeshError(f"{path}: its mesh is not the target read before; run deftransfer "
                        "correspond again")
    if len(doc.get("buffers", [])) > 1 or any("uri" in b for b in doc.get("buffers", [])):
        raise MeshError(f"{path}: keeps data in other files (buffer URIs); export it as one "
                        "glb (glTF Binary) to have results written in its structure")
    if doc.get("extensionsRequired"):
        raise MeshError(f"{path}: needs the extensions {', '.join(doc['extensionsRequired'])}; "
                        "export it without compression")
    if abs(np.linalg.det(inst.matrix[:3, :3])) < 1e-12 * max(
            float(np.abs(inst.matrix[:3, :3]).max()), 1e-300) ** 3:
        raise MeshError(f"{path}: its mesh node has a transform that cannot be inverted (a "
                        "zero scale); apply or fix the object's scale and export it again")
    return GlbTemplate(doc=doc, binary=binary, node=inst.node, mesh=inst.mesh,
                       matrix=inst.matrix, local=inst.local, vertex=vertex, blocks=inst.blocks)


def _turned(N: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Unit vectors N (k, 3) turned by the least rotation taking unit a to unit b, row by
    row (Rodrigues); where a and b are opposite, b."""
    v = np.cross(a, b)
    c = np.einsum("ij,ij->i", a, b)
    ok = c > -1 + 1e-6
    k = np.where(ok, 1 / np.where(ok, 1 + c, 1), 0.0)[:, None]
    out = N * c[:, None] + np.cross(v, N) + v * np.einsum("ij,ij->i", v, N)[:, None] * k
    out[~ok] = b[~ok]
    return _unit(out)


def glb_template_bytes(template: GlbTemplate, poses: PoseSet) -> bytes:
    """The glb of ``poses`` of a glb target, in that glb's structure (see
    :class:`_TemplateSink`, which writes it a batch of poses at a time)."""
    name = f"{poses.name}.glb"
    return dict(written_files(
        lambda new_file, header: _TemplateSink(new_file(name), name, header, template),
        poses))[name]


class _TemplateSink:
    """The glb of poses of a glb target, in that glb's structure.

    Everything in the target's glb is kept (nodes and their transforms, materials,
    textures, UVs, other meshes and animations); its mesh (the one read) gets one
    morph target per pose, named after it (``extras.targetNames``), in place of its
    own, and the ``_OBJ_VERTEX`` attribute (the mesh vertex of every glTF vertex).
    Poses are in the scene frame: they are stored in the mesh node's local frame, so
    the object keeps its transform. The POSITION deltas are sparse where poses leave
    vertices at rest; where the file has normals, every glTF vertex's normal is
    turned as the welded mesh's vertex normal turns (hard edges stay hard). With
    ``fps``, the mesh's weights animation (if any) is replaced by the sequence's.

    Streamed as :class:`_GlbSink` is: the template's binary chunk, then every pose's
    morph targets go to a scratch file as they come; ``close`` writes the document and
    copies the chunk after it.
    """

    def __init__(self, fh: BinaryIO, name: str, header: PoseHeader,
                 template: GlbTemplate) -> None:
        import copy

        self.fh, self.name, self.header, self.template = fh, name, header, template
        self.count = Counter(header)
        self.doc = doc = copy.deepcopy(template.doc)
        self.part = _scratch(fh)
        self.chunks = _Chunks(self.part)
        base = template.binary + b"\0" * (-len(template.binary) % 4)
        self.part.write(base)
        self.chunks.length = len(base)
        self.chunks.views = doc.setdefault("bufferViews", [])
        self.chunks.accessors = doc.setdefault("accessors", [])
        mesh = header.mesh
        self.inverse = np.linalg.inv(template.matrix)
        rest = template.local[_first_of(template.vertex, len(mesh.V))]
        self.N_rest = _unit(vertex_normals(rest, mesh.F, unit=False))
        self.prims = prims = doc["meshes"][template.mesh]["primitives"]
        self.file_normals = {
            pos: (_unit(glb_accessor(doc, template.binary, prims[ks[0]]["attributes"]["NORMAL"],
                                     mesh.path, MeshError))
                  if all("NORMAL" in prims[k]["attributes"] for k in ks) else None)
            for pos, _, _, ks in template.blocks}
        self.targets: dict[int, list[dict]] = {pos: [] for pos, _, _, _ in template.blocks}

    def write(self, V: np.ndarray, names: tuple[str, ...], comments: tuple[str, ...]) -> None:
        self.count.add(V)
        template, chunks, F = self.template, self.chunks, self.header.mesh.F
        for Vk in V:
            L = world_positions(self.inverse, Vk)
            N_pose = _unit(vertex_normals(L, F, unit=False))
            for pos, first, count, _ in template.blocks:
                rows = template.vertex[first : first + count]
                dV = L[rows].astype(np.float32) - template.local[first : first + count].astype(
                    np.float32)
                target = {"POSITION": chunks.accessor(dV, "VEC3", target=_ARRAY_BUFFER,
                                                      bounds=True, sparse=True)}
                N0 = self.file_normals[pos]
                if N0 is not None:
                    dN = _turned(N0, self.N_rest[rows], N_pose[rows]).astype(
                        np.float32) - N0.astype(np.float32)
                    target["NORMAL"] = chunks.accessor(dN, "VEC3", target=_ARRAY_BUFFER,
                                                       sparse=True)
                self.targets[pos].append(target)

    def close(self) -> list[tuple[str, int]]:
        self.count.check()
        doc, template, chunks, prims = self.doc, self.template, self.chunks, self.prims
        names, n = self.header.names, len(self.header.mesh.V)
        for pos, first, count, ks in template.blocks:
            ids = None
            if n <= 2**24 and not all(VERTEX_ATTRIBUTE in prims[k]["attributes"] for k in ks):
                ids = chunks.accessor(template.vertex[first : first + count].astype(np.float32),
                                      "SCALAR", target=_ARRAY_BUFFER)
            for k in ks:
                prims[k]["targets"] = self.targets[pos]
                if ids is not None:
                    prims[k]["attributes"][VERTEX_ATTRIBUTE] = ids
        entry = doc["meshes"][template.mesh]
        entry["weights"] = [0.0] * len(names)
        extras = entry.get("extras") if isinstance(entry.get("extras"), dict) else {}
        entry["extras"] = {**extras, "targetNames": list(names)}
        animations = _other_animations(doc, template.mesh)
        if self.header.fps is not None and len(names) and template.node is not None:
            animations.append(_weights_animation(chunks, len(names), self.header.fps,
                                                 node=template.node))
        if animations:
            doc["animations"] = animations
        else:
            doc.pop("animations", None)
        doc["asset"] = {**doc.get("asset", {}), "version": "2.0",
                        "generator": f"deftransfer {__version__}"}
        doc["buffers"] = [{**(doc.get("buffers") or [{}])[0], "byteLength": chunks.length}]
        head = _glb_head(doc, chunks.length)
        self.fh.write(head)
        self.part.seek(0)
        shutil.copyfileobj(self.part, self.fh, _COPY_BYTES)
        self.part.close()
        self.fh.close()
        return [(self.name, len(head) + chunks.length)]

    def abort(self) -> None:
        aborted(self.part)
        aborted(self.fh)


def _other_animations(doc: dict, mesh: int) -> list[dict]:
    """The document's animations without the weights channels of ``mesh``'s nodes (they
    animate its own morph targets, which the poses replace)."""
    users = {i for i, node in enumerate(doc.get("nodes", [])) if node.get("mesh") == mesh}
    animations = []
    for anim in doc.get("animations", []):
        channels = [c for c in anim.get("channels", []) if not (
            c.get("target", {}).get("path") == "weights"
            and c.get("target", {}).get("node") in users)]
        if channels:
            used = sorted({int(c["sampler"]) for c in channels})
            renumber = {old: new for new, old in enumerate(used)}
            anim["samplers"] = [anim["samplers"][i] for i in used]
            for c in channels:
                c["sampler"] = renumber[int(c["sampler"])]
            anim["channels"] = channels
            animations.append(anim)
    return animations

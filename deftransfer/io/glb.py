"""Binary glTF 2.0 (``.glb``): the target with one morph target per pose.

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

The reader takes the morph targets of a glb (ours, or one exported by Blender
with shape keys) as poses of a reference OBJ: vertices are matched through
``_OBJ_VERTEX`` or, without it, by their rest position.
"""

from __future__ import annotations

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
from ..errors import DeftransferWarning, PoseError
from ..geometry import vertex_normals
from ..mesh import Mesh, PoseHeader, PoseSet
from .files import read_bytes
from .mtl import DEFAULT_COLOR, read_mtl
from .obj import ObjSurface, fan_corners, obj_surface, recomputed_normals
from .sinks import Counter, NewFile, Sink, aborted, written_files

_MAGIC = b"glTF"
_JSON, _BIN = 0x4E4F534A, 0x004E4942
_FLOAT, _UINT = 5126, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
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
                                                    self.header.fps)]
        doc["buffers"] = [{"byteLength": self.chunks.length}]
        doc["bufferViews"] = self.chunks.views
        doc["accessors"] = self.chunks.accessors
        text = json.dumps(doc, separators=(",", ":")).encode()
        text += b" " * (-len(text) % 4)
        length = self.chunks.length
        total = 12 + 8 + len(text) + 8 + length
        self.fh.write(b"".join([_MAGIC, struct.pack("<II", 2, total),
                                struct.pack("<II", len(text), _JSON), text,
                                struct.pack("<II", length, _BIN)]))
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
    """A scratch file for the binary chunk: beside ``fh`` when it is a file on disk (in
    the staging folder; removed when closed), else in memory."""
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


def _weights_animation(chunks: _Chunks, P: int, fps: float) -> dict:
    """Pose ``i`` at weight 1 from time ``i / fps`` on (STEP): the (P, P) identity of its
    weights written a block of rows at a time."""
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
        "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
    }


def glb_sink(new_file: NewFile, header: PoseHeader) -> Sink:
    """The streaming writer of ``<name>.glb``: the mesh with a morph target per pose.

    With ``header.fps`` set, the poses are frames of a sequence and get a weights
    animation at that rate; with ``fps=None`` they are independent shapes
    (blendshapes) and get none.
    """
    name = f"{header.name}.glb"
    return _GlbSink(new_file(name), name, header)


def glb_bytes(poses: PoseSet) -> bytes:
    """The ``.glb`` file of ``poses`` (see :func:`glb_sink`)."""
    return dict(written_files(glb_sink, poses))[f"{poses.name}.glb"]


def glb_files(poses: PoseSet) -> Iterator[tuple[str, bytes]]:
    """``<name>.glb``: the writer of the ``glb`` format (see :func:`glb_sink`)."""
    return written_files(glb_sink, poses)


# --------------------------------------------------------------------------------------
# Reading


def glb_chunks(data: bytes, path: Path) -> tuple[dict, bytes]:
    """The JSON document and the binary chunk of the glb file ``data`` (read from ``path``).

    Raises
    ------
    PoseError
        Not a glb, another glTF version, invalid JSON, or truncated.
    """
    if len(data) < 20 or data[:4] != _MAGIC:
        raise PoseError(f"{path}: not a binary glTF file (.glb); export the poses as glb")
    version, total = struct.unpack_from("<II", data, 4)
    if version != 2:
        raise PoseError(f"{path}: glTF version {version}; deftransfer reads glTF 2.0")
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
                raise PoseError(f"{path}: its JSON chunk is not valid JSON ({err})") from err
        elif kind == _BIN and not binary:
            binary = body
        at += 8 + size
    if not isinstance(doc, dict) or total > len(data):
        raise PoseError(f"{path}: truncated or damaged glb; export it again")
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


def glb_accessor(doc: dict, binary: bytes, index: int, path: Path | None) -> np.ndarray:
    """Accessor ``index`` of a glb's :func:`glb_chunks` as a float64 (count, components)
    array (sparse ones too).

    Raises
    ------
    PoseError
        An accessor this reader cannot decode (external, compressed or out of range).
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
        raise PoseError(f"{path}: accessor {index} cannot be read ({err}); export the glb "
                        "with plain float positions (no compression or quantization)") from err


def _morph_targets(doc: dict, binary: bytes, path: Path):
    """The first mesh with morph targets: (mesh, rest (g, 3), deltas (P, g, 3), ids or None)."""
    meshes = [m for m in doc.get("meshes", []) if isinstance(m, dict)
              and m.get("primitives") and all(p.get("targets") for p in m["primitives"])]
    if not meshes:
        raise PoseError(f"{path}: has no mesh with morph targets (shape keys); export the "
                        "poses as shape keys")
    mesh = meshes[0]
    prims = mesh["primitives"]
    P = len(prims[0]["targets"])
    if any(len(p["targets"]) != P for p in prims):
        raise PoseError(f"{path}: its primitives have different numbers of morph targets")
    seen: dict[int, None] = {}
    base, ids, deltas = [], [], []
    for prim in prims:  # primitives that share their vertex data are read once
        attrs = prim.get("attributes", {})
        if "POSITION" not in attrs or attrs["POSITION"] in seen:
            continue
        seen[attrs["POSITION"]] = None
        base.append(glb_accessor(doc, binary, attrs["POSITION"], path))
        if VERTEX_ATTRIBUTE in attrs:
            ids.append(glb_accessor(doc, binary, attrs[VERTEX_ATTRIBUTE], path)[:, 0])
        deltas.append(np.stack([
            glb_accessor(doc, binary, t["POSITION"], path) if "POSITION" in t
            else np.zeros_like(base[-1]) for t in prim["targets"]]))
    if not base:
        raise PoseError(f"{path}: its mesh has no POSITION attribute")
    ids_all = np.concatenate(ids) if len(ids) == len(base) else None
    return mesh, np.concatenate(base), np.concatenate(deltas, axis=1), ids_all


def glb_poses(path: Path, reference: Mesh) -> tuple[list[str], np.ndarray]:
    """The morph targets of the first mesh of a glb that has them, as poses of ``reference``.

    Returns the target names (``extras.targetNames``, else ``<file>-<k>``) and the
    poses, (P, n, 3), in the reference's vertex order.

    Raises
    ------
    PoseError
        Not a glb, no morph targets, or a mesh that does not match the reference.
    """
    path = Path(path)
    doc, binary = glb_chunks(read_bytes(path, PoseError, "glb"), path)
    try:
        mesh, B, D, ids = _morph_targets(doc, binary, path)
    except PoseError:  # a ValueError too, but already says what is wrong
        raise
    except (AttributeError, KeyError, TypeError, IndexError, ValueError) as err:
        raise PoseError(f"{path}: its glTF mesh is malformed ({type(err).__name__}: {err}); "
                        "export it again") from err
    P = len(D)
    n = len(reference.V)
    diag = float(np.linalg.norm(np.ptp(reference.V, axis=0))) or 1.0
    where = f" ({reference.path.name})" if reference.path else ""
    if ids is not None:
        vertex = np.rint(ids).astype(np.int64)
        if vertex.min(initial=0) < 0 or vertex.max(initial=0) >= n:
            raise PoseError(f"{path}: its {VERTEX_ATTRIBUTE} refers to vertex "
                            f"{int(vertex.max())}; the source reference{where} has {n}")
    else:
        from scipy.spatial import cKDTree

        _, vertex = cKDTree(reference.V).query(B)
    dist = np.linalg.norm(B - reference.V[vertex], axis=1)
    covered = np.zeros(n, bool)
    covered[vertex] = True
    far = int((dist > MATCH_TOLERANCE * diag).sum())
    if far or not covered.all():
        raise PoseError(
            f"{path}: its rest mesh does not match the source reference{where} ({far} of "
            f"{len(B)} glb vertices are not at a reference vertex, {int((~covered).sum())} of "
            f"{n} reference vertices have no glb vertex); export the glb from the reference "
            "mesh, with its shape keys"
        )
    first = np.full(n, -1)
    first[vertex[::-1]] = np.arange(len(vertex))[::-1]
    # Where the file has the rest positions at float32 precision, so do the poses.
    poses = B[first][None] + D[:, first]
    if not np.isfinite(poses).all():
        raise PoseError(f"{path}: its morph targets have coordinates that are not finite")
    names = mesh.get("extras", {}).get("targetNames") if isinstance(
        mesh.get("extras"), dict) else None
    if not (isinstance(names, list) and len(names) == P and all(isinstance(s, str) and s
                                                                for s in names)):
        names = [f"{path.stem}-{k + 1:04d}" for k in range(P)]
    return list(names), poses

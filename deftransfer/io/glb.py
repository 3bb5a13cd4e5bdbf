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

import json
import struct
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import DeftransferWarning, PoseError
from ..geometry import vertex_normals
from ..mesh import Mesh, PoseSet
from .files import read_bytes
from .mtl import DEFAULT_COLOR, read_mtl
from .obj import fan_corners, obj_surface, recomputed_normals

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
    """The binary chunk, its buffer views and accessors, built up one array at a time."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.length = 0
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def view(self, data: np.ndarray, target: int | None = None) -> int:
        view = {"buffer": 0, "byteOffset": self.length, "byteLength": data.nbytes}
        if target is not None:
            view["target"] = target
        self.parts.append(data.tobytes())
        self.length += data.nbytes  # 4-byte elements: every view stays aligned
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


def glb_bytes(poses: PoseSet) -> bytes:
    """The ``.glb`` file of ``poses``: the mesh with a morph target per pose.

    With ``poses.fps`` set, the poses are frames of a sequence and get a weights
    animation at that rate; with ``fps=None`` they are independent shapes
    (blendshapes) and get none.
    """
    mesh = poses.mesh
    surface = obj_surface(mesh)
    rows, corner_gl = _gl_vertices(mesh, surface.corner_vt)
    chunks = _Chunks()
    V0 = mesh.V[rows[:, 0]].astype(np.float32)
    N0 = _gl_normals(mesh, mesh.V, rows).astype(np.float32)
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
    if len(mesh.V) <= 2**24:  # float32 holds every index exactly; else match by position
        attributes[VERTEX_ATTRIBUTE] = chunks.accessor(
            rows[:, 0].astype(np.float32), "SCALAR", target=_ARRAY_BUFFER)
    targets = []
    for V in poses.V_poses:
        dV = V[rows[:, 0]].astype(np.float32) - V0
        dN = _gl_normals(mesh, V, rows).astype(np.float32) - N0
        # Sparse where a pose leaves vertices exactly at rest (blendshapes, `still`).
        targets.append({"POSITION": chunks.accessor(dV, "VEC3", target=_ARRAY_BUFFER,
                                                    bounds=True, sparse=True),
                        "NORMAL": chunks.accessor(dN, "VEC3", target=_ARRAY_BUFFER,
                                                  sparse=True)})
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
    name = mesh.path.stem if mesh.path else "mesh"
    doc: dict = {
        "asset": {"version": "2.0", "generator": f"deftransfer {__version__}"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"name": name, "mesh": 0}],
        "meshes": [{"name": name, "primitives": primitives,
                    "weights": [0.0] * len(poses.names),
                    "extras": {"targetNames": list(poses.names)}}],
    }
    if surface.material_names:
        doc["materials"] = _materials(mesh, surface.material_names,
                                      surface.material_libraries)
    if poses.fps is not None and len(poses.names):
        P = len(poses.names)
        times = np.arange(P, dtype=np.float32) / np.float32(poses.fps)
        doc["animations"] = [{
            "name": "poses",
            "samplers": [{"input": chunks.accessor(times, "SCALAR", bounds=True),
                          "output": chunks.accessor(np.eye(P, dtype=np.float32).ravel(),
                                                    "SCALAR"),
                          "interpolation": "STEP"}],
            "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
        }]
    doc["buffers"] = [{"byteLength": chunks.length}]
    doc["bufferViews"] = chunks.views
    doc["accessors"] = chunks.accessors
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    binary = b"".join(chunks.parts)
    total = 12 + 8 + len(text) + 8 + len(binary)
    return b"".join([_MAGIC, struct.pack("<II", 2, total), struct.pack("<II", len(text), _JSON),
                     text, struct.pack("<II", len(binary), _BIN), binary])


def glb_files(poses: PoseSet) -> Iterator[tuple[str, bytes]]:
    """``<name>.glb``: the writer of the ``glb`` format (see :func:`glb_bytes`)."""
    yield f"{poses.name}.glb", glb_bytes(poses)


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

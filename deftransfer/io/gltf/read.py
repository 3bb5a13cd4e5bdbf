"""glTF meshes and poses in: :func:`read_gltf` (a ``.glb`` or ``.gltf`` file as a
mesh: a source or target reference) and :func:`gltf_poses` (its morph targets as poses).

What is read (docs/formats.md, "glTF as a mesh"): the scene's mesh nodes, node
transforms composed down its hierarchy, skins in their bind pose. A scene of several
meshes reads as one mesh of many parts, each named by its node (else its mesh); where
some meshes have morph targets, those are the mesh (the poses are theirs) and the
others are left out; ``object=NAME`` picks one. glTF vertices are welded back into mesh
vertices within each part through ``_OBJ_VERTEX`` (deftransfer wrote the file) or by
exact rest position and morph deltas; poses are matched to an OBJ reference by rest
position.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import warnings
from pathlib import Path

import numpy as np

from ...errors import DeftransferError, DeftransferWarning, MeshError, PoseError, quoted
from ...mesh import Mesh, Parts
from ..frames import Frames
from ..input_files import read_bytes
from .asset import GltfAsset, read_asset
from .scene import (
    VERTEX_ATTRIBUTE,
    Instance,
    matrices_of,
    mesh_nodes,
    morphing,
    node_world_matrices,
    read_instance,
    world_positions,
)

#: Rest positions closer than this (relative to the mesh's bounding-box diagonal)
#: are the same vertex when a glb without ``_OBJ_VERTEX`` is matched to an OBJ.
MATCH_TOLERANCE = 1e-5


@dataclasses.dataclass(frozen=True, eq=False)
class SceneMesh:
    """The mesh nodes of a glTF scene that are read, one after another.

    Attributes
    ----------
    instances : tuple of Instance
        The mesh nodes read (the parts), in node order.
    local : (g, 3) float array
        Every glTF vertex's rest position, as stored (its node's local frame).
    matrix : (4, 4) or (g, 4, 4) float array
        Local to scene frame: one for all vertices, or one per vertex.
    triangles : (t, 3) int array
        glTF vertex indices.
    deltas : (P, g, 3) float array
        Morph target POSITION deltas.
    ids : (g,) float array or None
        ``_OBJ_VERTEX``, read when the scene is one mesh whose primitives all have it.
    part_of_vertex, part_of_triangle : int arrays
        The instance of every glTF vertex and triangle.
    names : list of str or None
        The morph targets' names (``extras.targetNames`` of the first part).
    left_out : tuple of str
        Mesh nodes of the scene not read (static meshes beside ones with morph targets).
    """

    instances: tuple[Instance, ...]
    local: np.ndarray
    matrix: np.ndarray
    triangles: np.ndarray
    deltas: np.ndarray
    ids: np.ndarray | None
    part_of_vertex: np.ndarray
    part_of_triangle: np.ndarray
    names: list[str] | None
    left_out: tuple[str, ...] = ()


def _unique(names: list[str]) -> list[str]:
    """Names made unique by a count (``arm``, ``arm (2)``), as a scene may repeat them."""
    seen: dict[str, int] = {}
    out = []
    for name in names:
        seen[name] = seen.get(name, 0) + 1
        out.append(name if seen[name] == 1 else f"{name} ({seen[name]})")
    return out


def _chosen(asset: GltfAsset, *, morphs: bool, object: str | None) -> tuple[list, list[str]]:
    """The (node, mesh, world matrix) read, and the names of the scene's others."""
    path, error, doc = asset.path, asset.error, asset.doc
    meshes, nodes = doc.get("meshes", []), doc.get("nodes", [])
    found = mesh_nodes(doc)

    def label(f) -> str:
        node, m, _ = f
        return str((nodes[node].get("name") if node is not None else None)
                   or meshes[m].get("name") or f"mesh {m}")

    if not found:
        raise error(f"{path}: has no mesh in its scene; export the mesh as glTF")
    if object is not None:
        named = [f for f in found if object in (label(f), meshes[f[1]].get("name"))]
        if not named:
            known = ", ".join(quoted(label(f)) for f in found[:8])
            raise error(f"{path}: its scene has no mesh or node named {quoted(object)}; "
                        f"its meshes are {known}{' ...' if len(found) > 8 else ''}")
        found = named
    with_morphs = [f for f in found if morphing(meshes[f[1]])]
    if morphs and not with_morphs:
        raise error(f"{path}: has no mesh with morph targets (shape keys); export the "
                    "poses as shape keys")
    chosen = with_morphs or found
    return chosen, [label(f) for f in found if f not in chosen]


def gltf_objects(path: str | os.PathLike) -> tuple[str, ...]:
    """The names ``read_gltf(path, object=NAME)`` takes: every mesh node's name and its
    mesh's, in node order.

    Raises
    ------
    MeshError
        The file cannot be read.
    """
    asset = read_asset(path, MeshError, "mesh")
    doc = asset.doc
    try:
        found = mesh_nodes(doc)
        nodes, meshes = doc.get("nodes", []), doc.get("meshes", [])
        names = [n for node, m, _ in found for n in (
            nodes[node].get("name") if node is not None else None, meshes[m].get("name"))]
    except (AttributeError, KeyError, TypeError, IndexError, ValueError) as err:
        raise MeshError(f"{asset.path}: its glTF scene is malformed ({type(err).__name__}: "
                        f"{err}); export it again") from err
    return tuple(dict.fromkeys(str(n) for n in names if n))


def scene_mesh(asset: GltfAsset, *, morphs: bool = False, object: str | None = None) -> SceneMesh:
    """The :class:`SceneMesh` a glTF asset is read as (see the module's docstring).

    Raises
    ------
    MeshError or PoseError
        (``asset.error``) No mesh, no mesh named ``object``, no morph targets where
        ``morphs`` asks for them, parts with different numbers of them, or a part that
        cannot be read.
    """
    try:
        chosen, left_out = _chosen(asset, morphs=morphs, object=object)
        world = node_world_matrices(asset.doc)
    except DeftransferError:
        raise
    except (AttributeError, KeyError, TypeError, IndexError, ValueError) as err:
        raise asset.error(f"{asset.path}: its glTF scene is malformed ({type(err).__name__}: "
                          f"{err}); export it again") from err
    parts = [read_instance(asset, node, m, M, world) for node, m, M in chosen]
    P = {len(p.deltas) for p in parts}
    if len(P) > 1:
        raise asset.error(f"{asset.path}: its meshes have different numbers of morph targets "
                          f"({', '.join(str(len(p.deltas)) for p in parts)}); read one with "
                          "--object NAME")
    sizes = [len(p.local) for p in parts]
    starts = np.r_[0, np.cumsum(sizes)[:-1]].astype(np.int64)
    if all(p.matrix.ndim == 2 and np.array_equal(p.matrix, parts[0].matrix) for p in parts):
        matrix = parts[0].matrix
    else:
        matrix = np.concatenate([np.broadcast_to(p.matrix, (n, 4, 4)) if p.matrix.ndim == 2
                                 else p.matrix for p, n in zip(parts, sizes, strict=True)])
    triangles = [p.triangles + s for p, s in zip(parts, starts, strict=True)]
    return SceneMesh(
        instances=tuple(parts), local=np.concatenate([p.local for p in parts]), matrix=matrix,
        triangles=np.concatenate(triangles), deltas=np.concatenate([p.deltas for p in parts],
                                                                   axis=1),
        ids=parts[0].ids if len(parts) == 1 else None,
        part_of_vertex=np.repeat(np.arange(len(parts)), sizes),
        part_of_triangle=np.repeat(np.arange(len(parts)), [len(t) for t in triangles]),
        names=parts[0].names, left_out=tuple(left_out))


def welded(scene: SceneMesh, path: Path, error: type[DeftransferError]) -> np.ndarray:
    """The mesh vertex of every glTF vertex, (g,): vertices are numbered 0..n-1.

    By ``_OBJ_VERTEX`` when the file has it (deftransfer wrote it: the OBJ's order);
    else glTF vertices of one part that coincide exactly, at rest and in every morph
    target, are one vertex (a glTF exporter splits a vertex at UV and normal seams and
    between primitives), numbered in order of first appearance. Parts are never welded
    to each other.
    """
    if scene.ids is not None:
        vertex = np.rint(scene.ids).astype(np.int64)
        n = int(vertex.max(initial=-1)) + 1
        used = np.zeros(n, bool)
        used[vertex[vertex >= 0]] = True
        if vertex.min(initial=0) < 0 or not used.all():
            raise error(f"{path}: its {VERTEX_ATTRIBUTE} attribute does not number the vertices "
                        f"0 to {n - 1}; export the glb again")
        return vertex
    D = scene.deltas
    at = np.hstack([scene.local, scene.part_of_vertex[:, None].astype(np.float64)])
    first, label = _row_groups(at)
    # Only groups whose members morph differently are split by their deltas (rare: a
    # full key of every delta would take 1.4 s for 60,000 vertices and 50 targets).
    same = (D == D[:, first[label]]).all(axis=(0, 2))
    if not same.all():
        split = np.isin(label, label[~same])
        key = np.hstack([at[split], D[:, split].transpose(1, 0, 2).reshape(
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


def first_of(vertex: np.ndarray, n: int) -> np.ndarray:
    """The first glTF vertex of every mesh vertex, (n,)."""
    first = np.full(n, -1)
    first[vertex[::-1]] = np.arange(len(vertex))[::-1]
    return first


def welded_mesh(asset: GltfAsset, object: str | None = None
                ) -> tuple[SceneMesh, np.ndarray, np.ndarray]:
    """The scene's mesh (no morph targets read into poses), the mesh vertex of each of
    its glTF vertices (welded) and the mesh vertices' positions in the scene frame:
    what :func:`read_gltf` reads and a glTF target's results are checked against."""
    scene = scene_mesh(asset, object=object)
    vertex = welded(scene, asset.path, asset.error)
    first = first_of(vertex, int(vertex.max(initial=-1)) + 1)
    return scene, vertex, world_positions(matrices_of(scene.matrix, first), scene.local[first])


def _faces_out(scene: SceneMesh, F: np.ndarray) -> np.ndarray:
    """The triangles turned where a part's transform mirrors (glTF: clockwise is the
    front then), so that they face out in the scene frame."""
    for k, part in enumerate(scene.instances):
        M = part.matrix if part.matrix.ndim == 2 else part.matrix[0]
        if np.linalg.det(M[:3, :3]) < 0:
            rows = scene.part_of_triangle == k
            F[rows] = F[rows][:, [0, 2, 1]]
    return F


def _collapsed(V: np.ndarray, F: np.ndarray) -> bool:
    """True if the triangles have no area to speak of against their extent (a mesh
    placed at one point or on a line)."""
    extent = float(np.ptp(V, axis=0).max()) if len(V) else 0.0
    area = float(np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]),
                                axis=1).sum()) / 2
    return extent == 0.0 or area <= 1e-12 * extent * extent


def _named_parts(asset: GltfAsset, scene: SceneMesh) -> tuple[Parts | None, Parts | None]:
    """The mesh's parts (its mesh nodes if several, else its primitives' materials if
    several) and every triangle's material, as :class:`~deftransfer.mesh.Parts`."""
    materials = asset.doc.get("materials", [])
    material_of = np.concatenate([p.material_of for p in scene.instances])
    named = None
    if (material_of >= 0).any():
        used = np.unique(material_of)
        names = ["" if i < 0 else str((materials[i] if i < len(materials) else {}).get("name")
                                      or f"material {i}") for i in used.tolist()]
        named = Parts(tuple(_unique(names)), np.searchsorted(used, material_of), "material")
    if len(scene.instances) > 1:
        names = tuple(_unique([p.name for p in scene.instances]))
        return Parts(names, scene.part_of_triangle, "mesh"), named
    return (named if named is not None and len(named.names) > 1 else None), named


def read_gltf(path: str | os.PathLike, *, object: str | None = None) -> Mesh:
    """The mesh of a glTF file (``.glb`` or ``.gltf``): its scene's meshes, welded.

    Positions are in the scene (world) frame: the node transforms down the scene's
    hierarchy are applied (a mirroring one also turns the triangles, as glTF says),
    skins in their bind pose. A scene of several meshes gives one mesh of many
    :class:`~deftransfer.mesh.Parts`, named by node (else mesh); where some meshes have
    morph targets, only those are read. ``object`` reads the mesh or node of that name.

    Raises
    ------
    MeshError
        Not glTF, damaged, no mesh (named ``object``), no triangles, coordinates that
        are not finite or a collapsed mesh, or an accessor or extension that cannot be
        decoded (named, with the fix).
    """
    asset = read_asset(path, MeshError, "mesh")
    scene, vertex, V = welded_mesh(asset, object)
    path = asset.path
    F = _faces_out(scene, vertex[scene.triangles])
    if not len(F):
        raise MeshError(f"{path}: its mesh has no triangles (only points or lines); "
                        "deftransfer needs a surface mesh")
    if not np.isfinite(V).all():
        raise MeshError(f"{path}: its node transforms place vertices at coordinates that are "
                        "not finite; fix the transforms and export it again")
    if _collapsed(V, F):
        raise MeshError(f"{path}: its mesh reads as collapsed (no area: every vertex on one "
                        "point or line, a zero scale in its node transforms?); fix the file")
    parts, materials = _named_parts(asset, scene)
    return Mesh(V, F, path=path, faces_digest=hashlib.sha1(F.astype("<i8").tobytes()).hexdigest(),
                sha256=asset.sha256, parts=parts, materials=materials)


def reread_gltf(path: str | os.PathLike, *, V: np.ndarray, F: np.ndarray, sha256: str,
                layout: dict[str, np.ndarray]) -> Mesh | None:
    """The mesh of a glTF file read before (V and F from then), if the file is unchanged
    (else None), with its parts and materials when it was read whole; ``layout`` is
    unused (a glb's results keep the file's own structure).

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
    with warnings.catch_warnings():  # they were shown when the file was first read
        warnings.simplefilter("ignore", DeftransferWarning)
        whole = read_gltf(path)
    if whole.V.shape == np.shape(V) and np.array_equal(whole.V, V) and np.array_equal(
            whole.F, F):
        return whole  # with its parts and materials, for the results
    return Mesh(V, F, path=path, faces_digest=hashlib.sha1(  # one object of it (--object)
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


def _reference_vertex(scene: SceneMesh, B: np.ndarray, reference: Mesh,
                      path: Path) -> np.ndarray:
    """The reference vertex of every glTF vertex (B: their scene positions)."""
    n = len(reference.V)
    where = f" ({reference.path.name})" if reference.path else ""
    vertex = None
    if scene.ids is not None:
        vertex = np.rint(scene.ids).astype(np.int64)
        if vertex.min(initial=0) < 0 or vertex.max(initial=0) >= n:
            raise PoseError(f"{path}: its {VERTEX_ATTRIBUTE} refers to vertex "
                            f"{int(vertex.max())}; the source reference{where} has {n}")
    else:
        weld = welded(scene, path, PoseError)
        if int(weld.max(initial=-1)) + 1 == n and np.array_equal(
                B[first_of(weld, n)], reference.V):
            vertex = weld  # the reference is this glb's mesh
    diag = float(np.linalg.norm(np.ptp(reference.V, axis=0))) or 1.0
    vertex, far, uncovered = _matched(B, reference.V, diag, vertex)
    if far or uncovered:
        cause = next((why for why, frame in _OTHER_FRAMES
                      if not any(_matched(frame(scene.local, B), reference.V, diag)[1:])),
                     "export the glb from the reference mesh, with its shape keys, or use "
                     "the glb itself as the source reference")
        raise PoseError(
            f"{path}: its rest mesh does not match the source reference{where} ({far} of "
            f"{len(B)} glb vertices are not at a reference vertex, {uncovered} of {n} "
            "reference vertices have no glb vertex; compared the glb's positions in its "
            "scene frame, node transforms applied, with the reference file's); "
            f"{cause}")
    return vertex


def gltf_poses(path: Path, reference: Mesh) -> tuple[list[str], Frames]:
    """The morph targets of a glTF file's meshes as poses of ``reference``.

    The meshes are the scene's meshes with morph targets (all of them, as parts, each
    with as many targets); positions are in the scene (world) frame, as :func:`read_gltf`
    reads the rest mesh. Returns the target names (``extras.targetNames``, else
    ``<file>-<k>``) and the poses, (P, n, 3) lazy :class:`~deftransfer.io.frames.Frames`
    (placed a chunk at a time from the morph deltas), in the reference's vertex order:
    through ``_OBJ_VERTEX`` when the file has it; else the welded vertices when they are
    the reference's (the file is the reference), else by rest position.

    Raises
    ------
    PoseError
        Not glTF, no morph targets, or a mesh that does not match the reference (the
        message says in which frames positions were compared and the likely cause).
    """
    asset = read_asset(path, PoseError, "glb")
    path = asset.path
    scene = scene_mesh(asset, morphs=True)
    B = world_positions(scene.matrix, scene.local)
    vertex = _reference_vertex(scene, B, reference, path)
    poses = _MorphFrames(scene, first_of(vertex, len(reference.V)))
    if not poses.all_finite():
        raise PoseError(f"{path}: its morph targets have coordinates that are not finite")
    names = scene.names or [f"{path.stem}-{k + 1:04d}" for k in range(len(scene.deltas))]
    return list(names), poses


class _MorphFrames(Frames):
    """The poses of a glTF file's morph targets, placed in the scene frame a chunk at a
    time (the deltas are read; the (P, n, 3) poses are never all made at once)."""

    def __init__(self, scene: SceneMesh, first: np.ndarray) -> None:
        super().__init__(len(scene.deltas), len(first))
        self.scene, self.first = scene, first
        self.rest = scene.local[first][None]
        self.matrix = matrices_of(scene.matrix, first)

    def _read(self, start: int, stop: int) -> np.ndarray:
        return world_positions(self.matrix, self.rest + self.scene.deltas[start:stop, self.first])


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

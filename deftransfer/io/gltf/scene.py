"""A glTF scene's meshes as placed: node transforms down the hierarchy, skins in their
bind pose, and every mesh node's primitives read into one block of glTF vertices
(:class:`Instance`), in its node's local frame with the map to the scene frame.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np

from ...errors import DeftransferError, DeftransferWarning, quoted
from .accessors import accessor, draco_primitive
from .asset import GltfAsset

#: The custom attribute that records the OBJ vertex of every glTF vertex.
VERTEX_ATTRIBUTE = "_OBJ_VERTEX"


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
    """The world transform, (4, 4), of every node of a glTF document's scene, by index.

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
    """Points X (..., g, 3) mapped by the affine transform M: one (4, 4) for all, or one
    (g, 4, 4) per point (a skin's)."""
    if M.ndim == 2:
        return X @ M[:3, :3].T + M[:3, 3]
    return np.einsum("gij,...gj->...gi", M[:, :3, :3], X) + M[:, :3, 3]


def matrices_of(M: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """The transforms of the points ``rows`` of a (4, 4) or per-point (g, 4, 4) ``M``."""
    return M if M.ndim == 2 else M[rows]


@dataclasses.dataclass(frozen=True, eq=False)
class Instance:
    """One mesh node of a glTF scene, as stored (in its node's local frame)."""

    node: int | None  # the node that places it (None: a mesh no node uses)
    mesh: int
    name: str  # the node's name, else the mesh's
    matrix: np.ndarray  # (4, 4) or per glTF vertex (g, 4, 4): local -> scene frame
    local: np.ndarray  # (g, 3) rest positions of the glTF vertices, as stored
    triangles: np.ndarray  # (t, 3) glTF vertex indices
    material_of: np.ndarray  # (t,) the material of every triangle (-1: none)
    deltas: np.ndarray  # (P, g, 3) morph target POSITION deltas (P may be 0)
    ids: np.ndarray | None  # (g,) the _OBJ_VERTEX attribute, when every primitive has it
    #: (POSITION accessor, first glTF vertex, vertex count, primitives that use it)
    blocks: tuple[tuple[int, int, int, tuple[int, ...]], ...]
    names: list[str] | None  # extras.targetNames
    skin: str | None = None  # what the skin did ("bind pose", or why it was not used)
    compressed: tuple[str, ...] = ()  # extensions its primitives were decoded from


def morphing(mesh: dict) -> bool:
    """True if every primitive of the glTF ``mesh`` has morph targets."""
    prims = mesh.get("primitives") if isinstance(mesh, dict) else None
    return bool(prims) and all(isinstance(p, dict) and p.get("targets") for p in prims)


def mesh_nodes(doc: dict) -> list[tuple[int | None, int, np.ndarray]]:
    """(node, mesh, world matrix) of every mesh node of the scene, in node order (the
    document's meshes, unplaced, when no node places any)."""
    nodes = doc.get("nodes", [])
    world = node_world_matrices(doc)
    found = [(i, int(nodes[i]["mesh"]), world[i]) for i in sorted(world) if "mesh" in nodes[i]]
    if not found and not any("mesh" in n for n in nodes):
        found = [(None, k, np.eye(4)) for k in range(len(doc.get("meshes", [])))]
    return found


def triangles_of(idx: np.ndarray, mode: int) -> np.ndarray:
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


class _Blocks:
    """The vertex blocks of one glTF mesh's primitives, read one primitive at a time."""

    def __init__(self, asset: GltfAsset, P: int, skinned: bool) -> None:
        self.asset, self.P, self.skinned = asset, P, skinned
        self.blocks: dict[int, list] = {}
        self.local, self.ids, self.deltas, self.joints, self.weights = [], [], [], [], []
        self.triangles, self.material_of, self.compressed = [], [], []
        self.start = 0

    def attribute(self, prim: dict, decoded: dict | None, name: str, **kw) -> np.ndarray:
        if decoded is not None and name in decoded:
            return decoded[name]
        return accessor(self.asset, prim["attributes"][name], **kw)

    def add(self, k: int, prim: dict) -> None:
        attrs = prim["attributes"]
        pos = int(attrs["POSITION"])
        decoded = draco_primitive(self.asset, prim, k)
        if decoded is not None:
            self.compressed.append("KHR_draco_mesh_compression")
            pos = -1 - k  # a Draco primitive's vertices are its own
        if pos in self.blocks:
            self.blocks[pos][3].append(k)
        else:
            self.new_block(pos, k, prim, decoded)
        mode = int(prim.get("mode", 4))
        if mode < 4:
            return  # points and lines add no triangles
        _, first, count, _ = self.blocks[pos]
        if decoded is not None:
            idx = decoded["indices"][:, 0]
        elif prim.get("indices") is not None:
            idx = accessor(self.asset, prim["indices"])[:, 0]
        else:
            idx = np.arange(count, dtype=float)
        idx = idx.astype(np.int64)
        if len(idx) and (idx.min() < 0 or idx.max() >= count):
            raise ValueError(f"primitive {k}'s indices use vertex {int(idx.max())}, it has "
                             f"{count}")
        tris = triangles_of(idx, mode) + first
        self.triangles.append(tris)
        material = prim.get("material")
        self.material_of.append(np.full(len(tris), -1 if material is None else int(material)))

    def new_block(self, pos: int, k: int, prim: dict, decoded: dict | None) -> None:
        attrs = prim["attributes"]
        X = self.attribute(prim, decoded, "POSITION")
        self.blocks[pos] = [int(attrs["POSITION"]), self.start, len(X), [k]]
        self.start += len(X)
        self.local.append(X)
        if VERTEX_ATTRIBUTE in attrs:
            self.ids.append(self.attribute(prim, decoded, VERTEX_ATTRIBUTE)[:, 0])
        D = np.zeros((self.P, len(X), 3))
        for j, t in enumerate(prim.get("targets") or []):
            if "POSITION" in t:
                D[j] = accessor(self.asset, t["POSITION"], zeros=True)
        self.deltas.append(D)
        if self.skinned:
            has = "JOINTS_0" in attrs and "WEIGHTS_0" in attrs
            self.joints.append(self.attribute(prim, decoded, "JOINTS_0") if has else None)
            self.weights.append(self.attribute(prim, decoded, "WEIGHTS_0") if has else None)


def read_instance(asset: GltfAsset, node: int | None, m: int, M: np.ndarray,
                  world: dict[int, np.ndarray]) -> Instance:
    """The glTF mesh ``m`` placed by ``node`` (world matrix M), its primitives' vertices
    one after another. Primitives that share their POSITION accessor share their
    vertices (read once); points and lines add no triangles.

    Raises
    ------
    MeshError or PoseError
        (``asset.error``) A malformed mesh, an accessor that cannot be read, or
        coordinates that are not finite.
    """
    path, error, doc = asset.path, asset.error, asset.doc
    nodes = doc.get("nodes", [])
    try:
        mesh = doc["meshes"][m]
        prims = mesh["primitives"]
        P = len(prims[0].get("targets") or [])
        if any(len(p.get("targets") or []) != P for p in prims):
            raise error(f"{path}: mesh {m}'s primitives have different numbers of morph "
                        "targets; export it again")
        skinned = node is not None and "skin" in nodes[node]
        b = _Blocks(asset, P, skinned)
        for k, prim in enumerate(prims):
            b.add(k, prim)
        names = mesh.get("extras", {}).get("targetNames") if isinstance(
            mesh.get("extras"), dict) else None
        label = ((nodes[node].get("name") if node is not None else None) or mesh.get("name")
                 or f"mesh {m}")
    except DeftransferError:
        raise
    except (AttributeError, KeyError, TypeError, IndexError, ValueError) as err:
        raise error(f"{path}: mesh {m} is malformed ({type(err).__name__}: {err}); "
                    "export it again") from err
    if not b.local:
        raise error(f"{path}: mesh {m} has no POSITION attribute")
    rest, D = np.concatenate(b.local), np.concatenate(b.deltas, axis=1)
    skin = None
    if skinned:
        M, skin = _bind_pose(asset, node, b, rest, M, world)
    if not (np.isfinite(rest).all() and np.isfinite(D).all() and np.isfinite(M).all()):
        raise error(f"{path}: mesh {m} ({quoted(str(label))}) has coordinates that are not "
                    "finite (NaN or infinite); fix them in the file and export it again")
    if not (isinstance(names, list) and len(names) == P and all(isinstance(s, str) and s
                                                                for s in names)):
        names = None
    triangles = np.concatenate(b.triangles) if b.triangles else np.zeros((0, 3), np.int64)
    return Instance(
        node=node, mesh=m, name=str(label), matrix=M, local=rest, triangles=triangles,
        material_of=(np.concatenate(b.material_of) if b.material_of
                     else np.zeros(0, np.int64)).astype(np.int64),
        deltas=D, ids=np.concatenate(b.ids) if len(b.ids) == len(b.local) else None,
        blocks=tuple((x[0], x[1], x[2], tuple(x[3])) for x in b.blocks.values()), names=names,
        skin=skin, compressed=tuple(dict.fromkeys(b.compressed)))


def _skin_problem(asset: GltfAsset, skin: dict, b: _Blocks, world: dict[int, np.ndarray]
                  ) -> tuple[str | None, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """Why a skin cannot place its mesh (None if it can), and its joint matrices, the
    joints and weights of every glTF vertex."""
    joints = [int(j) for j in skin.get("joints", [])]
    if not joints:
        return "it has no joints", None, None, None
    missing = [j for j in joints if j not in world]
    if missing:
        return f"its joint node {missing[0]} is not in the scene", None, None, None
    if any(x is None for x in b.joints):
        return "its vertices are not assigned to joints (no JOINTS_0/WEIGHTS_0)", None, None, None
    if "inverseBindMatrices" in skin:
        ibm = accessor(asset, skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
        if len(ibm) < len(joints):
            return "it has fewer inverse bind matrices than joints", None, None, None
    else:
        ibm = np.broadcast_to(np.eye(4), (len(joints), 4, 4))
    det = np.linalg.det(ibm[:, :3, :3])
    if not np.isfinite(ibm).all() or (np.abs(det) < 1e-12).any():
        return "an inverse bind matrix cannot be inverted (a zero scale)", None, None, None
    J = np.stack([world[j] for j in joints]) @ ibm[: len(joints)]
    idx = np.concatenate(b.joints).astype(np.int64)
    w = np.concatenate(b.weights)
    if idx.shape[1] != w.shape[1] or idx.max(initial=0) >= len(joints) or idx.min(initial=0) < 0:
        return "its vertices name joints it does not have", None, None, None
    total = w.sum(axis=1)
    if (total <= 1e-6).any():
        return (f"{int((total <= 1e-6).sum())} vertices have no joint weight (unassigned)",
                None, None, None)
    return None, J, idx, w / total[:, None]


def _bind_pose(asset: GltfAsset, node: int, b: _Blocks, rest: np.ndarray, M: np.ndarray,
               world: dict[int, np.ndarray]) -> tuple[np.ndarray, str]:
    """The transforms that place a skinned mesh as a viewer shows it: every vertex by
    its joints' world transforms times their inverse bind matrices, blended by its
    weights (glTF ignores the mesh node's own transform). A skin that cannot place it
    (joints missing, unassigned or not invertible, or a collapsed result) leaves the
    mesh at its own positions, placed by its node, with a warning naming the skin."""
    doc = asset.doc
    s = int(doc["nodes"][node]["skin"])
    skin = doc["skins"][s]
    name = quoted(skin.get("name") or f"skin {s}")
    problem, J, idx, w = _skin_problem(asset, skin, b, world)
    if problem is None:
        per_vertex = np.einsum("gk,gkij->gij", w, J[idx])
        if np.allclose(per_vertex, per_vertex[:1], rtol=0,
                       atol=1e-9 * max(float(np.abs(per_vertex).max()), 1.0)):
            per_vertex = per_vertex[0]
        placed = world_positions(per_vertex, rest)
        extent = float(np.ptp(rest, axis=0).max()) if len(rest) else 0.0
        if not np.isfinite(placed).all():
            problem = "it places vertices at non-finite coordinates"
        elif len(rest) > 1 and float(np.ptp(placed, axis=0).max()) <= 1e-9 * extent:
            problem = "it collapses the mesh to a point"
        else:
            return per_vertex, "bind pose"
    warnings.warn(f"{asset.path}: {name} cannot place its mesh ({problem}); the mesh is read "
                  "at its own positions, placed by its node", DeftransferWarning, stacklevel=5)
    return M, f"not used: {problem}"

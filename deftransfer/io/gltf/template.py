"""Results for a glb target, written into that glb's own document: its nodes,
materials, textures and other meshes kept, the poses as its mesh's morph targets.
"""

from __future__ import annotations

import copy
import dataclasses
import shutil
from pathlib import Path
from typing import BinaryIO

import numpy as np

from ... import __version__
from ...errors import MeshError
from ...geometry import vertex_normals
from ...mesh import Mesh, PoseHeader, PoseSet
from ..sinks import Counter, aborted, written_files
from .accessors import accessor
from .asset import GltfAsset, read_asset
from .chunks import ARRAY_BUFFER, COPY_BYTES, Chunks, glb_head, scratch, unit, weights_animation
from .read import first_of, welded_mesh
from .scene import VERTEX_ATTRIBUTE, matrices_of, world_positions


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
    matrix : (4, 4) or (g, 4, 4) float array
        The node's world transform (or every glTF vertex's, a skin's): results (scene
        frame) are stored in its local frame.
    local : (g, 3) float array
        The glTF vertices' rest positions, as stored.
    vertex : (g,) int array
        The mesh vertex (welded, :func:`read_glb`'s order) of every glTF vertex.
    blocks : tuple
        ``(POSITION accessor, first glTF vertex, count, primitives)`` of every vertex block.
    asset : GltfAsset
        The file read (its accessors are read again for the normals).
    """

    doc: dict
    binary: bytes
    node: int | None
    mesh: int
    matrix: np.ndarray
    local: np.ndarray
    vertex: np.ndarray
    blocks: tuple[tuple[int, int, int, tuple[int, ...]], ...]
    asset: GltfAsset | None = None


def glb_template(mesh: Mesh) -> GlbTemplate | None:
    """The :class:`GlbTemplate` of results for ``mesh`` if it was read from a glTF file
    of one mesh node (None for a mesh of another file or of arrays, or of several glTF
    meshes: its results are written as a plain glb).

    Raises
    ------
    MeshError
        The file no longer holds ``mesh`` (changed since it was read), keeps its data in
        several buffers, or its mesh's node transform cannot be inverted.
    """
    path = mesh.path
    if path is None or mesh.extra is not None or Path(path).suffix.lower() not in (
            ".glb", ".gltf"):
        return None
    asset = read_asset(path, MeshError, "mesh")
    scene, vertex, V = welded_mesh(asset)
    path, doc = asset.path, asset.doc
    if len(scene.instances) > 1:
        return None  # a scene of parts (or one of them, picked): written as a plain glb
    if V.shape != mesh.V.shape or not np.array_equal(V, mesh.V):
        raise MeshError(f"{path}: its mesh is not the target read before; run deftransfer "
                        "correspond again")
    if len(asset.buffers) > 1 or (asset.binary and asset.external):
        raise MeshError(f"{path}: keeps data in other files (buffer URIs); export it as one "
                        "glb (glTF Binary) to have results written in its structure")
    M = scene.matrix if scene.matrix.ndim == 3 else scene.matrix[None]
    det = np.abs(np.linalg.det(M[:, :3, :3]))
    if (det < 1e-12 * np.maximum(np.abs(M[:, :3, :3]).max(axis=(1, 2)), 1e-300) ** 3).any():
        raise MeshError(f"{path}: its mesh node has a transform that cannot be inverted (a "
                        "zero scale); apply or fix the object's scale and export it again")
    inst = scene.instances[0]
    return GlbTemplate(doc=doc, binary=(asset.buffers[0] or b"") if asset.buffers else b"",
                       node=inst.node, mesh=inst.mesh, matrix=scene.matrix, local=scene.local,
                       vertex=vertex, blocks=inst.blocks, asset=asset)


def turned(N: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Unit vectors N (k, 3) turned by the least rotation taking unit a to unit b, row by
    row (Rodrigues); where a and b are opposite, b."""
    v = np.cross(a, b)
    c = np.einsum("ij,ij->i", a, b)
    ok = c > -1 + 1e-6
    k = np.where(ok, 1 / np.where(ok, 1 + c, 1), 0.0)[:, None]
    out = N * c[:, None] + np.cross(v, N) + v * np.einsum("ij,ij->i", v, N)[:, None] * k
    out[~ok] = b[~ok]
    return unit(out)


def glb_template_bytes(template: GlbTemplate, poses: PoseSet) -> bytes:
    """The glb of ``poses`` of a glb target, in that glb's structure (see
    :class:`TemplateSink`, which writes it a batch of poses at a time)."""
    name = f"{poses.name}.glb"
    return dict(written_files(
        lambda new_file, header: TemplateSink(new_file(name), name, header, template),
        poses))[name]


class TemplateSink:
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

    Streamed as the plain glb is: the template's binary chunk, then every pose's
    morph targets go to a scratch file as they come; ``close`` writes the document and
    copies the chunk after it.
    """

    def __init__(self, fh: BinaryIO, name: str, header: PoseHeader,
                 template: GlbTemplate) -> None:
        self.fh, self.name, self.header, self.template = fh, name, header, template
        self.count = Counter(header)
        self.doc = doc = copy.deepcopy(template.doc)
        self.part = scratch(fh)
        self.chunks = Chunks(self.part)
        base = template.binary + b"\0" * (-len(template.binary) % 4)
        self.part.write(base)
        self.chunks.length = len(base)
        self.chunks.views = doc.setdefault("bufferViews", [])
        self.chunks.accessors = doc.setdefault("accessors", [])
        mesh = header.mesh
        first = first_of(template.vertex, len(mesh.V))
        self.inverse = np.linalg.inv(matrices_of(template.matrix, first))
        rest = template.local[first]
        self.N_rest = unit(vertex_normals(rest, mesh.F, unit=False))
        self.prims = prims = doc["meshes"][template.mesh]["primitives"]
        self.file_normals = {
            pos: (unit(accessor(template.asset, prims[ks[0]]["attributes"]["NORMAL"]))
                  if all("NORMAL" in prims[k]["attributes"] for k in ks) else None)
            for pos, _, _, ks in template.blocks}
        self.targets: dict[int, list[dict]] = {pos: [] for pos, _, _, _ in template.blocks}

    def write(self, V: np.ndarray, names: tuple[str, ...], comments: tuple[str, ...]) -> None:
        self.count.add(V)
        template, chunks, F = self.template, self.chunks, self.header.mesh.F
        for Vk in V:
            L = world_positions(self.inverse, Vk)
            N_pose = unit(vertex_normals(L, F, unit=False))
            for pos, first, count, _ in template.blocks:
                rows = template.vertex[first : first + count]
                dV = L[rows].astype(np.float32) - template.local[first : first + count].astype(
                    np.float32)
                target = {"POSITION": chunks.accessor(dV, "VEC3", target=ARRAY_BUFFER,
                                                      bounds=True, sparse=True)}
                N0 = self.file_normals[pos]
                if N0 is not None:
                    dN = turned(N0, self.N_rest[rows], N_pose[rows]).astype(
                        np.float32) - N0.astype(np.float32)
                    target["NORMAL"] = chunks.accessor(dN, "VEC3", target=ARRAY_BUFFER,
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
                                      "SCALAR", target=ARRAY_BUFFER)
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
            animations.append(weights_animation(chunks, len(names), self.header.fps,
                                                 node=template.node))
        if animations:
            doc["animations"] = animations
        else:
            doc.pop("animations", None)
        doc["asset"] = {**doc.get("asset", {}), "version": "2.0",
                        "generator": f"deftransfer {__version__}"}
        buffer = {k: v for k, v in (doc.get("buffers") or [{}])[0].items() if k != "uri"}
        doc["buffers"] = [{**buffer, "byteLength": chunks.length}]
        head = glb_head(doc, chunks.length)
        self.fh.write(head)
        self.part.seek(0)
        shutil.copyfileobj(self.part, self.fh, COPY_BYTES)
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

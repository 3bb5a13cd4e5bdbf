"""Blender meshes <-> the library's arrays: vertex positions, triangles, shape keys and
the evaluated mesh of every frame. Mesh-local coordinates throughout (the object's
transform is not applied), in Blender's vertex order (marker indices refer to it).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from deftransfer.errors import DeftransferError
from deftransfer.geometry import fan_corners
from deftransfer.io import mesh_from_arrays
from deftransfer.mesh import Mesh


def positions(vertices) -> np.ndarray:
    """The ``co`` of a mesh's vertices or a shape key's points, (n, 3) float64."""
    flat = np.empty(3 * len(vertices), np.float32)
    vertices.foreach_get("co", flat)
    return flat.reshape(-1, 3).astype(np.float64)


def synced(obj) -> None:
    """Bring an object's mesh data up to date with its edit mode, if it is in it."""
    if obj.mode == "EDIT":
        obj.update_from_editmode()


def mesh_of(obj) -> Mesh:
    """The rest mesh of a mesh object: its vertices and its polygons fan-triangulated as
    an OBJ of them is (:func:`deftransfer.io.read_obj`)."""
    if obj is None or obj.type != "MESH":
        raise DeftransferError(f"{getattr(obj, 'name', 'nothing')}: not a mesh object; "
                               "choose mesh objects as source and target")
    synced(obj)
    me = obj.data
    if not len(me.polygons):
        raise DeftransferError(f"{obj.name}: has no faces; deftransfer needs a surface mesh")
    sizes = np.empty(len(me.polygons), np.int64)
    me.polygons.foreach_get("loop_total", sizes)
    corner = np.empty(len(me.loops), np.int64)
    me.loops.foreach_get("vertex_index", corner)
    _, corners = fan_corners(sizes)
    return mesh_from_arrays(positions(me.vertices), corner[corners])


def shape_keys(obj) -> tuple[list[str], np.ndarray]:
    """The names and positions (P, n, 3) of an object's shape keys but its basis.

    Raises
    ------
    DeftransferError
        The object has no shape key but the basis.
    """
    keys = obj.data.shape_keys
    blocks = [] if keys is None else [k for k in keys.key_blocks if k != keys.reference_key]
    if not blocks:
        raise DeftransferError(f"{obj.name}: has no shape keys but the basis; add the shapes "
                               "to transfer as shape keys of the source")
    return [k.name for k in blocks], np.stack([positions(k.data) for k in blocks])


def set_shape_keys(obj, names: list[str], V_poses: np.ndarray) -> None:
    """Make (or update) shape keys ``names`` of ``obj`` at positions ``V_poses``, relative
    to its basis (added from the mesh when it has none)."""
    if obj.data.shape_keys is None:
        obj.shape_key_add(name="Basis", from_mix=False)
    keys = obj.data.shape_keys
    for name, V in zip(names, V_poses, strict=True):
        block = keys.key_blocks.get(name) or obj.shape_key_add(name=name, from_mix=False)
        block.data.foreach_set("co", np.ascontiguousarray(V, np.float32).ravel())
        block.relative_key = keys.reference_key
    obj.data.update()


def evaluated_frames(context, obj, frames: range, n: int,
                     step: Callable[[int], None] = lambda k: None) -> np.ndarray:
    """The evaluated mesh of ``obj`` (armature, shape keys, modifiers) at every frame,
    (P, n, 3); the scene is set back to its frame after.

    Raises
    ------
    DeftransferError
        A frame's mesh has not ``n`` vertices (a modifier that adds or removes some).
    """
    scene = context.scene
    was = scene.frame_current, scene.frame_subframe
    out = np.empty((len(frames), n, 3))
    try:
        for k, frame in enumerate(frames):
            scene.frame_set(frame)
            evaluated = obj.evaluated_get(context.evaluated_depsgraph_get())
            mesh = evaluated.to_mesh()
            try:
                if len(mesh.vertices) != n:
                    raise DeftransferError(
                        f"{obj.name}: its evaluated mesh at frame {frame} has "
                        f"{len(mesh.vertices)} vertices, its rest mesh {n}; move the "
                        "modifiers that add or remove vertices (Subdivision, ...) after the "
                        "deforming ones and turn them off for the transfer")
                out[k] = positions(mesh.vertices)
            finally:
                evaluated.to_mesh_clear()
            step(k)
    finally:
        scene.frame_set(was[0], subframe=was[1])
    return out

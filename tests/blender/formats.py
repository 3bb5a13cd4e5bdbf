"""Run inside Blender (``blender -b --factory-startup --python formats.py -- ARGS``): jobs
on deftransfer's formats, several in one Blender start.

An export job does what a user does to hand a scene to deftransfer as glb, without applying any
transform: imports the source OBJ with Blender's OBJ importer (which puts the Y-up to
Z-up turn into the object's rotation), adds a shape key per pose (the pose OBJs'
positions, in the object's local frame like the basis), and exports the object as glb
with its shape keys; imports the target OBJ and exports it as glb too. Saves to
out.npz the source object's ``rotation`` (Euler XYZ) for the test to check.
With ``seen`` in in.npz, imports that glb instead and saves what Blender sees of it
(see :func:`seen`). With ``glb`` in in.npz, plays deftransfer's results (see
:func:`played`).

ARGS: in.npz (source, target, poses (P, n, 3), names, source_glb, target_glb; or seen; or
the inputs of :func:`played`) out.npz, and more such pairs: each is done in turn from an
empty scene.
"""

import sys

import numpy as np

# Debian's Blender 3.4 glTF importer uses np.bool, which NumPy 1.24 removed
# (NumPy 2 has it again): alias it before the add-on is imported.
if not hasattr(np, "bool"):
    np.bool = bool

import bpy  # noqa: E402


def imported(path):
    before = set(bpy.context.scene.objects)
    bpy.ops.wm.obj_import(filepath=path)
    (obj,) = set(bpy.context.scene.objects) - before
    return obj


def export_only(obj, path):
    bpy.ops.object.select_all(action="DESELECT")
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.export_scene.gltf(filepath=path, export_format="GLB", use_selection=True,
                              export_morph=True, export_animations=False)


def seen(path, out):
    """What Blender's glTF importer makes of ``path``: the mesh object's world matrix,
    material count, shape key names and shape keys in world coordinates (Blender's)."""
    bpy.ops.import_scene.gltf(filepath=path)
    (obj,) = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    keys = obj.data.shape_keys.key_blocks
    co = np.empty((len(keys), 3 * len(obj.data.vertices)))
    for i, k in enumerate(keys):
        k.data.foreach_get("co", co[i])
    M = np.array(obj.matrix_world)
    co = co.reshape(len(keys), -1, 3) @ M[:3, :3].T + M[:3, 3]
    np.savez(out, matrix=M, materials=len(obj.data.materials),
             key_names=np.array([k.name for k in keys]), key_world=co)


def evaluated(obj):
    depsgraph = bpy.context.evaluated_depsgraph_get()
    mesh = obj.evaluated_get(depsgraph).to_mesh()
    co = np.empty(3 * len(mesh.vertices))
    mesh.vertices.foreach_get("co", co)
    obj.evaluated_get(depsgraph).to_mesh_clear()
    return co.reshape(-1, 3)


def shape_keys(obj):
    """The names of ``obj``'s shape keys, and each key's positions (K, n, 3)."""
    keys = obj.data.shape_keys.key_blocks
    co = np.empty((len(keys), 3 * len(obj.data.vertices)))
    for i, k in enumerate(keys):
        k.data.foreach_get("co", co[i])
    return np.array([k.name for k in keys]), co.reshape(len(keys), -1, 3)


def played(inp, path):
    """Imports a glb with Blender's own glTF importer and plays a PC2 and an MDD file
    through the Mesh Cache modifier on the imported target OBJ, then saves what
    Blender sees to ``path``:

    * ``key_names``, ``key_co`` (K, n, 3): the shape keys of the imported mesh;
    * ``fcurve_paths``, ``fcurve_frames`` (K-1, P): the keyframes of its action;
    * ``glb_frames`` (P, n, 3): the evaluated mesh at each keyframe's frame;
    * the imported mesh exported again by Blender's glTF exporter, to ``exported``;
    * ``sparse_key_names``, ``sparse_key_co``: the shape keys of ``sparse_glb``;
    * ``pc2`` and ``mdd`` (P, n, 3): the target OBJ, imported by Blender's OBJ importer,
      with a Mesh Cache modifier (Frame Start 1), evaluated at scene frames 1..P.

    ``inp``: fps, poses, and the obj, glb, sparse_glb, pc2, mdd, exported paths."""
    out = {}
    scene = bpy.context.scene
    scene.render.fps = int(inp["fps"])
    bpy.ops.import_scene.gltf(filepath=str(inp["glb"]))
    obj = next(o for o in scene.objects if o.type == "MESH")
    out["key_names"], out["key_co"] = shape_keys(obj)
    action = obj.data.shape_keys.animation_data.action
    out["fcurve_paths"] = np.array([fc.data_path for fc in action.fcurves])
    out["fcurve_frames"] = np.array([[kp.co[0] for kp in fc.keyframe_points]
                                     for fc in action.fcurves])
    frames = sorted({float(f) for f in out["fcurve_frames"].ravel()})
    glb_frames = []
    for f in frames:
        scene.frame_set(int(round(f)))
        glb_frames.append(evaluated(obj))
    out["glb_frames"] = np.array(glb_frames)
    out["glb_frame_numbers"] = np.array(frames)
    # And back out, as a user exports shape keys from Blender (deftransfer reads it).
    scene.frame_set(0)
    bpy.ops.object.select_all(action="DESELECT")
    obj.select_set(True)
    bpy.ops.export_scene.gltf(filepath=str(inp["exported"]), export_format="GLB",
                              use_selection=True, export_morph=True, export_animations=False)

    # A glb whose deltas are sparse accessors (poses that leave vertices at rest).
    before = set(scene.objects)
    bpy.ops.import_scene.gltf(filepath=str(inp["sparse_glb"]))
    (sparse,) = [o for o in set(scene.objects) - before if o.type == "MESH"]
    out["sparse_key_names"], out["sparse_key_co"] = shape_keys(sparse)

    for fmt in ("pc2", "mdd"):
        # The target OBJ as a user imports it: Blender's importer keeps the vertex order
        # of a one-object file (and turns y-up into z-up with the object's rotation).
        before = set(scene.objects)
        bpy.ops.wm.obj_import(filepath=str(inp["obj"]))
        (cached,) = set(scene.objects) - before
        mod = cached.modifiers.new("cache", "MESH_CACHE")
        mod.cache_format = fmt.upper()
        mod.filepath = str(inp[fmt])
        mod.frame_start = 1.0
        got = []
        for f in range(1, int(inp["poses"]) + 1):
            scene.frame_set(f)
            got.append(evaluated(cached))
        out[fmt] = np.array(got)
    np.savez(path, **out)


def main(args):
    for job, out in zip(args[::2], args[1::2], strict=True):
        export(job, out)


def export(job, out):
    inp = np.load(job)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if "seen" in inp:
        return seen(str(inp["seen"]), out)
    if "glb" in inp:
        return played(inp, out)
    source = imported(str(inp["source"]))
    source.shape_key_add(name="Basis", from_mix=False)
    for name, V in zip(inp["names"].tolist(), inp["poses"], strict=True):
        key = source.shape_key_add(name=name, from_mix=False)
        key.data.foreach_set("co", np.ascontiguousarray(V, np.float32).ravel())
    export_only(source, str(inp["source_glb"]))
    target = imported(str(inp["target"]))
    export_only(target, str(inp["target_glb"]))
    np.savez(out, rotation=np.array(source.rotation_euler))


main(sys.argv[sys.argv.index("--") + 1 :])

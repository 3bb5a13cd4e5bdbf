"""Run inside Blender (``blender -b --factory-startup --python export_glb.py -- ARGS``).

Does what a user does to hand a scene to deftransfer as glb, without applying any
transform: imports the source OBJ with Blender's OBJ importer (which puts the Y-up to
Z-up turn into the object's rotation), adds a shape key per pose (the pose OBJs'
positions, in the object's local frame like the basis), and exports the object as glb
with its shape keys; imports the target OBJ and exports it as glb too. Saves to
out.npz the source object's ``rotation`` (Euler XYZ) for the test to check.
With ``seen`` in in.npz, imports that glb instead and saves what Blender sees of it
(see :func:`seen`).

ARGS: in.npz (source, target, poses (P, n, 3), names, source_glb, target_glb; or seen)
out.npz, and more such pairs: each is done in turn from an empty scene (one Blender start
for several jobs).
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


def main(args):
    for job, out in zip(args[::2], args[1::2], strict=True):
        export(job, out)


def export(job, out):
    inp = np.load(job)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if "seen" in inp:
        return seen(str(inp["seen"]), out)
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

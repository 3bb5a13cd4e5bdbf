"""Run inside Blender (``blender -b --factory-startup --python export_glb.py -- ARGS``).

Does what a user does to hand a scene to deftransfer as glb, without applying any
transform: imports the source OBJ with Blender's OBJ importer (which puts the Y-up to
Z-up turn into the object's rotation), adds a shape key per pose (the pose OBJs'
positions, in the object's local frame like the basis), and exports the object as glb
with its shape keys; imports the target OBJ and exports it as glb too. Saves to
out.npz the source object's ``rotation`` (Euler XYZ) for the test to check.

ARGS: in.npz (source, target, poses (P, n, 3), names, source_glb, target_glb) out.npz
"""

import sys

import bpy
import numpy as np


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


def main(args):
    inp = np.load(args[0])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    source = imported(str(inp["source"]))
    source.shape_key_add(name="Basis", from_mix=False)
    for name, V in zip(inp["names"].tolist(), inp["poses"], strict=True):
        key = source.shape_key_add(name=name, from_mix=False)
        key.data.foreach_set("co", np.ascontiguousarray(V, np.float32).ravel())
    export_only(source, str(inp["source_glb"]))
    target = imported(str(inp["target"]))
    export_only(target, str(inp["target_glb"]))
    np.savez(args[1], rotation=np.array(source.rotation_euler))


main(sys.argv[sys.argv.index("--") + 1 :])

"""Run inside Blender's Python (bpy): what Blender's own USD importer makes of USD files.

ARGS: out.npz, then USD files. Each file is imported into an empty scene; for its one mesh
object out.npz gets, under ``<k>_`` (k: the file's place in ARGS): the shape key names
and positions (``keys``, ``key_co``: the mesh's own coordinates), the scene's frame range
and the evaluated mesh at every frame of it (``frames``: what the Mesh Sequence Cache
plays), the material count and the UV layer count.
"""

import sys

import bpy
import numpy as np


def mesh_positions(mesh):
    co = np.empty(3 * len(mesh.vertices))
    mesh.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def imported(path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=path)
    scene = bpy.context.scene
    (obj,) = [o for o in scene.objects if o.type == "MESH"]
    out = {"materials": len(obj.data.materials), "uv_layers": len(obj.data.uv_layers),
           "range": np.array([scene.frame_start, scene.frame_end])}
    keys = obj.data.shape_keys
    blocks = list(keys.key_blocks) if keys else []
    out["keys"] = np.array([k.name for k in blocks])
    co = np.zeros((len(blocks), len(obj.data.vertices), 3))
    for i, k in enumerate(blocks):
        flat = np.empty(3 * len(k.data))
        k.data.foreach_get("co", flat)
        co[i] = flat.reshape(-1, 3)
    out["key_co"] = co
    frames = []
    if scene.frame_end > scene.frame_start:
        for f in range(scene.frame_start, scene.frame_end + 1):
            scene.frame_set(f)
            evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
            mesh = evaluated.to_mesh()
            frames.append(mesh_positions(mesh))
            evaluated.to_mesh_clear()
    out["frames"] = np.array(frames) if frames else np.zeros((0, len(obj.data.vertices), 3))
    return out


def main(args):
    out, paths = args[0], args[1:]
    saved = {}
    for k, path in enumerate(paths):
        for name, value in imported(path).items():
            saved[f"{k}_{name}"] = value
    np.savez(out, **saved)


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:])

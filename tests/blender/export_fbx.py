"""Run inside Blender's Python (bpy): FBX files made by Blender's own FBX exporter, with
the OBJ files of the same objects (Blender's OBJ exporter, its defaults: Y-up, object
transforms applied) as the truth to read them back against.

ARGS: a folder. Writes there:

* ``head.fbx``: an icosphere with two shape keys (``smile``, ``jaw open``), turned,
  moved and scaled non-uniformly, in a scene whose unit scale is 0.01 (1 unit = 1 cm);
  ``head.obj`` (the basis) and ``head-<key>.obj`` (each key at full weight), in units;
* ``two.fbx``: a cube with a shape key and a turned sphere, two objects; ``two.obj``;
* ``empty.fbx``: a scene of one empty, no geometry.
"""

import sys
from pathlib import Path

import bpy


def fresh(unit_scale=1.0):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.scene.unit_settings.scale_length = unit_scale


def obj_export(path):
    bpy.ops.wm.obj_export(filepath=str(path), export_materials=False, export_uv=False,
                          export_normals=False)


def main(folder):
    folder = Path(folder)
    fresh(0.01)
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2, radius=1.0)
    head = bpy.context.object
    head.name = "Head"
    head.rotation_euler = (0.4, -0.3, 1.1)
    head.location = (0.5, -2.0, 3.0)
    head.scale = (1.0, 1.3, 0.8)
    head.shape_key_add(name="Basis")
    for name, (axis, amount) in {"smile": (0, 0.3), "jaw open": (2, -0.5)}.items():
        key = head.shape_key_add(name=name)
        for point in key.data:
            if point.co[axis] > 0.2:
                point.co[1] += amount * point.co[axis]
    for key in head.data.shape_keys.key_blocks[1:]:
        key.value = 0.0  # (a new shape key can start at 1)
    bpy.ops.export_scene.fbx(filepath=str(folder / "head.fbx"), apply_unit_scale=True,
                             bake_anim=False)
    obj_export(folder / "head.obj")
    for key in head.data.shape_keys.key_blocks[1:]:
        key.value = 1.0
        obj_export(folder / f"head-{key.name}.obj")
        key.value = 0.0

    fresh()
    bpy.ops.mesh.primitive_cube_add(size=2, location=(1, 2, 3))
    cube = bpy.context.object
    cube.name = "Box"
    cube.shape_key_add(name="Basis")
    up = cube.shape_key_add(name="up")
    for point in up.data:
        if point.co.z > 0:
            point.co.z += 1
    up.value = 0.0
    bpy.ops.mesh.primitive_uv_sphere_add(segments=8, ring_count=5, location=(4, 0, 0),
                                         rotation=(0.5, 0, 0))
    bpy.context.object.name = "Ball"
    bpy.ops.export_scene.fbx(filepath=str(folder / "two.fbx"), bake_anim=False)
    obj_export(folder / "two.obj")

    fresh()
    bpy.ops.object.empty_add()
    bpy.ops.export_scene.fbx(filepath=str(folder / "empty.fbx"), bake_anim=False)


if __name__ == "__main__":
    main(sys.argv[sys.argv.index("--") + 1] if "--" in sys.argv else sys.argv[1])

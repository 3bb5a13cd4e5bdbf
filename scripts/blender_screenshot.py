"""The picture of the Blender add-on in docs/blender.png: the demo's two creatures with
its markers loaded, the panel in the sidebar, the pairs drawn in the viewport.

Run inside Blender with a window (the bpy module has none); headless, under Xvfb::

    xvfb-run -s "-screen 0 1600x1000x24" blender --factory-startup --enable-event-simulate \\
        --python scripts/blender_screenshot.py -- docs/blender.png

with this checkout on PYTHONPATH. Debian's Blender 3.4 made the committed picture, as a
new user first sees the panel: no engine yet, and the Install SciPy button (a PATH with
no deftransfer on it, a HOME without one, a fresh BLENDER_USER_RESOURCES folder).
"""

import sys
from pathlib import Path

import bpy

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import deftransfer.blender  # noqa: E402
from deftransfer.io import read_obj  # noqa: E402

DEMO = ROOT / "deftransfer" / "demo"
OUT = Path(sys.argv[sys.argv.index("--") + 1]).resolve()


def mesh_object(name, mesh, x):
    me = bpy.data.meshes.new(name)
    me.from_pydata(mesh.V.tolist(), [], mesh.F.tolist())
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    obj.location.y, obj.rotation_euler.x = x, 1.5708  # the OBJs are Y-up
    return obj


def scene() -> None:
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    deftransfer.blender.register()
    settings = bpy.context.scene.deftransfer
    settings.source = mesh_object("source", read_obj(DEMO / "source.obj"), 1.2)
    settings.target = mesh_object("target", read_obj(DEMO / "target.obj"), -0.6)
    bpy.ops.deftransfer.load_markers(filepath=str(DEMO / "markers.yml"))
    settings.active_marker = 2


def view3d():
    for area in bpy.context.window.screen.areas:
        if area.type == "VIEW_3D":
            region = next(r for r in area.regions if r.type == "WINDOW")
            return area, region, next(r for r in area.regions if r.type == "UI")
    raise RuntimeError("no 3D view")


def cropped(path: Path, area) -> None:
    """Keep the part of the 3D view with the creatures and the panel, of the screenshot
    at ``path`` (the outliner, the properties and the empty floor go), as an RGB PNG."""
    import numpy as np

    shot = bpy.data.images.load(str(path))
    w, h = shot.size
    pixels = np.empty(w * h * 4, np.float32)
    shot.pixels.foreach_get(pixels)
    top, x0 = area.y + area.height, area.x + area.width // 5
    pixels = pixels.reshape(h, w, 4)[top - int(0.72 * area.height):top, x0:area.x + area.width]
    out = bpy.data.images.new("cropped", pixels.shape[1], pixels.shape[0])
    out.pixels.foreach_set(np.ascontiguousarray(pixels).ravel())
    bpy.context.scene.view_settings.view_transform = "Standard"  # the colours as shown
    settings = bpy.context.scene.render.image_settings
    settings.file_format, settings.color_mode, settings.compression = "PNG", "RGB", 100
    out.save_render(str(path))


def step(k=[0]):  # noqa: B006 - the step counter of the timer
    window = bpy.context.window
    area, region, sidebar = view3d()
    k[0] += 1
    if k[0] == 1:
        window.event_simulate(type="ESC", value="PRESS")  # the splash
        window.event_simulate(type="ESC", value="RELEASE")
        scene()
        area.spaces[0].show_region_ui = True
        area.spaces[0].overlay.show_floor = True
        with bpy.context.temp_override(area=area, region=region):
            bpy.ops.view3d.view_axis(type="RIGHT")
            bpy.ops.view3d.view_all()
        return 0.5
    if k[0] == 2:  # the sidebar's left edge dragged 120 pixels to the left: wider
        x, y = sidebar.x + 1, sidebar.y + sidebar.height // 2
        window.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
        window.event_simulate(type="LEFTMOUSE", value="PRESS", x=x, y=y)
        for dx in range(10, 130, 10):
            window.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x - dx, y=y)
        window.event_simulate(type="LEFTMOUSE", value="RELEASE", x=x - 120, y=y)
        return 0.5
    if k[0] == 3:  # a click on the sidebar's third tab: Tool, View, deftransfer
        x, y = sidebar.x + sidebar.width - 10, sidebar.y + sidebar.height - 127
        window.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
        window.event_simulate(type="LEFTMOUSE", value="PRESS", x=x, y=y)
        window.event_simulate(type="LEFTMOUSE", value="RELEASE", x=x, y=y)
        return 0.5
    if k[0] == 4:
        window.event_simulate(type="MOUSEMOVE", value="NOTHING", x=region.x + 5, y=region.y + 5)
        return 1.0
    bpy.ops.screen.screenshot(filepath=str(OUT))
    cropped(OUT, area)
    bpy.ops.wm.quit_blender()
    return None


bpy.app.timers.register(step, first_interval=1.0)

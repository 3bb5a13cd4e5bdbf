"""Run by a Python that has the ``bpy`` module (tests/test_blender_addon.py): the add-on in
a real Blender, every operator, and what Blender then holds saved to an .npz.

ARGS: in.npz out.npz. ``in.npz`` holds ``Vs, Fs, Fs_sizes, Vt, Ft`` (the meshes; the
source's polygons flat, with their sizes), ``shapes``
(K, n, 3) and ``shape_names``, ``markers`` (the marker file's path), ``folder`` (for
the .blend, the PC2 and saved markers) and ``mode``:

* ``repo``: :func:`deftransfer.blender.register`, then every operator: pairs added
  (by index and by the vertices selected in multi-object edit mode) and removed, a
  row selected, markers saved, three of them mirrored, then the markers loaded again, shape keys
  transferred (twice, and again after a marker changed: the correspondences made are
  counted), and the animation of frames 2-5 (shape key values, a twist modifier and
  an armature, keyed) transferred; the target's shape keys and the source's and target's
  evaluated frames are saved; then ``head_V, head_F`` (a head) made the active object,
  with a shape key ``jawOpen`` already, and "ARKit Shapes from Template" pressed with the
  marker file ``head_markers`` (its shape keys saved); then the panel's option
  ``w_identity`` set to ``option_w_identity`` and the shape keys transferred again, and
  a text option that does not read refused;
* ``zip``: ``in.npz``'s ``zip`` installed with ``bpy.ops.preferences.addon_install``
  and enabled with ``addon_utils`` in a Python that cannot import deftransfer (so the
  add-on uses the zip's copy), its preferences set to the executable ``exe``; the
  markers loaded and the shape keys transferred;
* ``stock``: as a new user in a Python with nothing but bpy: the zip installed and
  enabled, the YAML markers loaded, the Install button pressed (the package index),
  shape keys and the animation transferred, and Uninstall pressed; the panel's engine
  line before and after, the times and the install's one line are saved.
"""

import importlib.util
import shutil
import sys
import time
from pathlib import Path

import bpy
import numpy as np


def mesh_object(name, V, F):
    me = bpy.data.meshes.new(name)
    me.from_pydata(V.tolist(), [], [list(map(int, f)) for f in F])
    me.update()
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def key_positions(obj):
    blocks = obj.data.shape_keys.key_blocks
    out = np.empty((len(blocks), len(obj.data.vertices) * 3), np.float32)
    for k, block in enumerate(blocks):
        block.data.foreach_get("co", out[k])
    return [b.name for b in blocks], out.reshape(len(blocks), -1, 3)


def evaluated(obj):
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    me = ev.to_mesh()
    co = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    ev.to_mesh_clear()
    return co.reshape(-1, 3)


def build_scene(data):
    faces = np.split(data["Fs"], np.cumsum(data["Fs_sizes"])[:-1])
    source = mesh_object("source", data["Vs"], faces)
    target = mesh_object("target", data["Vt"], data["Ft"])
    # Object transforms play no part (mesh-local coordinates).
    source.location, source.rotation_euler = (3.0, 0.0, 0.0), (0.3, 0.0, 1.2)
    target.scale = (2.0, 2.0, 2.0)
    source.shape_key_add(name="Basis", from_mix=False)
    for name, V in zip(data["shape_names"], data["shapes"], strict=True):
        key = source.shape_key_add(name=str(name), from_mix=False)
        key.data.foreach_set("co", V.astype(np.float32).ravel())
    settings = bpy.context.scene.deftransfer
    settings.source, settings.target = source, target
    return source, target, settings


def finished(result):
    assert result == {"FINISHED"}, result


def edit_mode_pair(source, target, s, t):
    """add_pair() with vertex s active on the source, t on the target (multi-object edit)."""
    import bmesh

    view_layer = bpy.context.view_layer
    for obj in (source, target):
        obj.select_set(True)
    view_layer.objects.active = source
    bpy.ops.object.mode_set(mode="EDIT")
    for obj, index in ((source, s), (target, t)):
        bm = bmesh.from_edit_mesh(obj.data)
        bm.verts.ensure_lookup_table()
        for v in bm.verts:
            v.select = False
        bm.verts[index].select = True
        bm.select_history.add(bm.verts[index])
        bmesh.update_edit_mesh(obj.data)
    finished(bpy.ops.deftransfer.add_pair())
    bpy.ops.object.mode_set(mode="OBJECT")


def rigged(obj):
    """A two-bone armature deforming ``obj``: its upper half follows the upper bone, which
    turns about z from frame 1 to frame 6."""
    rig = bpy.data.objects.new("rig", bpy.data.armatures.new("rig"))
    bpy.context.scene.collection.objects.link(rig)
    bpy.context.view_layer.objects.active = rig
    bpy.ops.object.mode_set(mode="EDIT")
    lower = rig.data.edit_bones.new("lower")
    lower.head, lower.tail = (0, -1, 0), (0, 0, 0)
    upper = rig.data.edit_bones.new("upper")
    upper.head, upper.tail, upper.parent = (0, 0, 0), (0, 1, 0), lower
    bpy.ops.object.mode_set(mode="OBJECT")
    y = np.array([v.co.y for v in obj.data.vertices])
    for name, chosen in (("lower", y <= 0), ("upper", y > 0)):
        obj.vertex_groups.new(name=name).add(np.flatnonzero(chosen).tolist(), 1.0, "REPLACE")
    obj.modifiers.new("rig", "ARMATURE").object = rig
    bone = rig.pose.bones["upper"]
    bone.rotation_mode = "XYZ"
    for frame, angle in ((1, 0.0), (6, 0.6)):
        bone.rotation_euler = (0.0, 0.0, angle)
        bone.keyframe_insert("rotation_euler", frame=frame)


def transfer_animation(source, target, folder, out):
    """Animate the source (its shape keys' values, a twist and an armature, keyed over
    frames 1-6), transfer frames 2-5 and save both objects' evaluated frames."""
    blocks = source.data.shape_keys.key_blocks
    for frame, values in ((1, (0, 0, 0)), (3, (1, 0, 0.5)), (6, (0, 1, 1))):
        for block, value in zip(blocks[1:], values, strict=True):
            block.value = value
            block.keyframe_insert("value", frame=frame)
    twist = source.modifiers.new("twist", "SIMPLE_DEFORM")
    twist.deform_method, twist.deform_axis = "TWIST", "Y"
    for frame, angle in ((1, 0.0), (6, 0.8)):
        twist.angle = angle
        twist.keyframe_insert("angle", frame=frame)
    rigged(source)
    bpy.ops.wm.save_as_mainfile(filepath=str(folder / "scene.blend"))
    start = time.perf_counter()
    finished(bpy.ops.deftransfer.transfer_animation(frame_start=2, frame_end=5))
    out["animation_seconds"] = time.perf_counter() - start
    frames = range(2, 6)
    source_frames, target_frames = [], []
    for frame in frames:
        bpy.context.scene.frame_set(frame)
        source_frames.append(evaluated(source))
        target_frames.append(evaluated(target))
    out["source_frames"], out["target_frames"] = source_frames, target_frames
    source.modifiers["rig"].show_viewport = False  # what the armature adds at frame 5
    out["rig_moves"] = float(np.abs(evaluated(source) - source_frames[-1]).max())
    source.modifiers["rig"].show_viewport = True
    mod = target.modifiers["deftransfer"]
    out["pc2"] = bpy.path.abspath(mod.filepath)
    out["modifier_first"] = target.modifiers[0].name == "deftransfer"


def refused(op, **kwargs):
    """The error an operator reports (bpy.ops raises it in background mode)."""
    try:
        op(**kwargs)
    except RuntimeError as err:
        return str(err)
    raise AssertionError(f"{op} did not refuse {kwargs}")


def repo(data, folder, out):
    import deftransfer.blender
    from deftransfer.blender import engine

    bpy.ops.wm.read_factory_settings(use_empty=True)
    deftransfer.blender.register()
    source, target, settings = build_scene(data)
    calls = []
    correspond = engine.LibraryEngine.correspond
    engine.LibraryEngine.correspond = lambda self, *a, **k: (calls.append(1),
                                                             correspond(self, *a, **k))[1]
    markers = str(data["markers"])
    finished(bpy.ops.deftransfer.load_markers(filepath=markers))
    out["loaded"] = [(p.source_vertex, p.target_vertex) for p in settings.markers]
    finished(bpy.ops.deftransfer.add_pair(source_vertex=100, target_vertex=300))
    edit_mode_pair(source, target, 101, 301)
    out["errors"] = [
        refused(bpy.ops.deftransfer.add_pair, source_vertex=0, target_vertex=5),
        refused(bpy.ops.deftransfer.add_pair, source_vertex=100000, target_vertex=0),
        refused(bpy.ops.deftransfer.add_pair),  # object mode: no active vertex
        refused(bpy.ops.deftransfer.transfer_animation, frame_start=5, frame_end=2),
    ]
    out["added"] = [(p.source_vertex, p.target_vertex) for p in settings.markers][-2:]
    settings.active_marker = len(settings.markers) - 1
    finished(bpy.ops.deftransfer.remove_pair())
    finished(bpy.ops.deftransfer.remove_pair())
    out["after_remove"] = [(p.source_vertex, p.target_vertex) for p in settings.markers]
    settings.active_marker = 2
    out["selected"] = [[v.index for v in obj.data.vertices if v.select]
                       for obj in (source, target)]
    bpy.ops.object.mode_set(mode="EDIT")  # both objects, as selected above
    settings.active_marker = 3
    for obj in (source, target):
        obj.update_from_editmode()
    out["selected_in_edit_mode"] = [[v.index for v in obj.data.vertices if v.select]
                                    for obj in (source, target)]
    bpy.ops.object.mode_set(mode="OBJECT")
    finished(bpy.ops.deftransfer.save_markers(filepath=str(folder / "saved.yml")))
    for k in sorted(set(range(len(settings.markers))) - {0, 4, 8}, reverse=True):
        finished(bpy.ops.deftransfer.remove_pair(index=k))
    finished(bpy.ops.deftransfer.mirror_pairs())
    out["mirrored"] = [(p.source_vertex, p.target_vertex) for p in settings.markers]
    finished(bpy.ops.deftransfer.load_markers(filepath=markers))

    settings.source = target  # no shape keys
    out["errors"].append(refused(bpy.ops.deftransfer.transfer_shape_keys))
    settings.source = source
    finished(bpy.ops.deftransfer.transfer_shape_keys())
    out["key_names"], out["key_co"] = key_positions(target)
    finished(bpy.ops.deftransfer.transfer_shape_keys())  # unchanged: the cached one
    settings.markers[0].target_vertex += 1
    finished(bpy.ops.deftransfer.transfer_shape_keys())  # a marker changed: a new one
    out["correspondences"] = len(calls)
    settings.markers[0].target_vertex -= 1

    transfer_animation(source, target, folder, out)
    arkit_shapes(data, out)
    with_an_option(data, settings, target, calls, out)


class Layout:
    """What the panel's draw code asks of a layout, recorded: the properties it shows."""

    def __init__(self, shown):
        self.shown = shown

    def __getattr__(self, name):  # box, column, row, label, separator: more of the same
        return lambda *a, **k: self

    def prop(self, data, name, **k):
        self.shown.append(name)


def drawn_options(settings, shown):
    """The properties the panel's Options box shows, open (``shown``) or closed."""
    from deftransfer.blender import ui

    settings.show_options, drawn = shown, []
    ui.draw_options(Layout(drawn), settings)
    settings.show_options = False
    return ",".join(drawn)


def with_an_option(data, settings, target, calls, out):
    """The panel's options (scene.deftransfer.options): one set to a non-default value
    changes the transfer as its CLI flag does (a new correspondence: it is one of its
    settings); a text that does not read as its flag is refused."""
    from deftransfer.blender import props
    from deftransfer.settings import Constraints, Settings

    out["option_names"] = sorted(p.identifier for p in settings.options.bl_rna.properties
                                 if p.identifier not in ("rna_type", "name"))
    options, constraints = props.options_of(settings)  # untouched: the declared defaults
    out["options_drawn"] = [drawn_options(settings, shown) for shown in (False, True)]
    out["option_defaults"] = options == Settings() and repr(constraints.to_dict()) == repr(
        Constraints().to_dict())
    settings.options.fixed = "1, x"
    out["option_error"] = refused(bpy.ops.deftransfer.transfer_shape_keys)
    settings.options.fixed = ""
    settings.options.w_identity = float(data["option_w_identity"])
    before = len(calls)
    finished(bpy.ops.deftransfer.transfer_shape_keys())
    out["option_key_co"] = key_positions(target)[1][1:]  # (not the basis)
    out["option_correspondences"] = len(calls) - before


def arkit_shapes(data, out):
    """The ARKit button on a head that has a shape key of one of the names already."""
    head = mesh_object("head", data["head_V"], data["head_F"])
    head.shape_key_add(name="Basis", from_mix=False)
    head.shape_key_add(name="jawOpen", from_mix=False).data[0].co.x += 1.0
    head.shape_key_add(name="smirk", from_mix=False)
    bpy.context.view_layer.objects.active = head
    out["arkit_errors"] = [refused(bpy.ops.deftransfer.arkit_shapes,
                                   filepath=str(data["folder"]) + "/missing.yml")]
    # The template's correspondence with this head and markers, as a first press keeps
    # it: the CLI's (making one is the executable engine's test; here, in Blender's
    # Python without CHOLMOD, it takes 16 s of CPU).
    from deftransfer.blender import meshdata, operators

    kept = operators.template_folder(meshdata.mesh_of(head), Path(str(data["head_markers"])))
    kept.mkdir(parents=True, exist_ok=True)
    shutil.copy(str(data["head_correspondence"]), kept)
    finished(bpy.ops.deftransfer.arkit_shapes(filepath=str(data["head_markers"])))
    out["arkit_names"], out["arkit_co"] = key_positions(head)
    # The button's own options as Blender registered them: name, default, choices.
    rna = bpy.ops.deftransfer.arkit_shapes.get_rna_type().properties
    out["arkit_options"] = [
        f"{p.identifier}={p.default}:{','.join(i.identifier for i in p.enum_items)}"
        for p in rna if p.identifier not in ("rna_type", "filepath", "filter_glob")]
    # The panel's icon for the button is one Blender has.
    icons = bpy.types.UILayout.bl_rna.functions["operator"].parameters["icon"].enum_items
    out["arkit_icon"] = "USER" in icons.keys()


def from_zip(data, folder, out):
    import addon_utils

    # As in a Blender without deftransfer: the add-on must use its own copy.
    sys.meta_path[:] = [f for f in sys.meta_path  # an editable install's finder (a class)
                        if not str(getattr(f, "__module__", "")).startswith("__editable__")]
    assert importlib.util.find_spec("deftransfer") is None, (
        "deftransfer is installed here other than editable (pip install -e, as .ci/run does)")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    finished(bpy.ops.preferences.addon_install(filepath=str(data["zip"])))
    addon_utils.enable("deftransfer_blender", default_set=True)
    prefs = bpy.context.preferences.addons["deftransfer_blender"].preferences
    prefs.engine, prefs.executable = "EXECUTABLE", str(data["exe"])
    source, target, settings = build_scene(data)
    finished(bpy.ops.deftransfer.load_markers(filepath=str(data["markers"])))
    finished(bpy.ops.deftransfer.transfer_shape_keys())
    out["key_names"], out["key_co"] = key_positions(target)
    out["module"] = sys.modules["deftransfer_blender"].__file__
    out["library"] = sys.modules["deftransfer"].__file__


def stock(data, folder, out):
    """As a new user in a stock Blender (nothing but bpy): install the zip, enable it, load
    the YAML markers, press Install (the package index), transfer, uninstall."""
    import addon_utils

    assert importlib.util.find_spec("yaml") is None, "PyYAML is here: not a stock Blender"
    assert importlib.util.find_spec("scipy") is None, "SciPy is here: not a stock Blender"
    bpy.ops.wm.read_factory_settings(use_empty=True)
    finished(bpy.ops.preferences.addon_install(filepath=str(data["zip"])))
    addon_utils.enable("deftransfer_blender", default_set=True)
    addon = sys.modules["deftransfer_blender"]
    context = bpy.context
    out["status_before"] = addon.ui.status(context).text
    source, target, settings = build_scene(data)
    finished(bpy.ops.deftransfer.load_markers(filepath=str(data["markers"])))
    out["loaded"] = [(p.source_vertex, p.target_vertex) for p in settings.markers]
    out["refused_before"] = refused(bpy.ops.deftransfer.transfer_shape_keys)
    start = time.perf_counter()
    try:
        bpy.ops.deftransfer.install_solver()
    except RuntimeError as err:  # the one line the button reports
        out["install_error"] = str(err)
        return
    out["install_seconds"] = time.perf_counter() - start
    out["install_line"] = addon.install.progress.result
    out["status_after"] = addon.ui.status(context).text
    out["site"] = [p.name for p in addon.install.blender_site_folder().iterdir()]
    start = time.perf_counter()
    finished(bpy.ops.deftransfer.transfer_shape_keys())
    out["shape_keys_seconds"] = time.perf_counter() - start
    out["key_names"], out["key_co"] = key_positions(target)
    transfer_animation(source, target, folder, out)
    out["scipy"] = sys.modules["scipy"].__file__
    finished(bpy.ops.deftransfer.uninstall_solver())
    out["uninstall_line"] = addon.install.progress.result
    out["site_after"] = addon.install.blender_site_folder().exists()


def main():
    args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    data = dict(np.load(args[0], allow_pickle=False))
    folder = Path(str(data["folder"]))
    out = {}
    {"repo": repo, "zip": from_zip, "stock": stock}[str(data["mode"])](data, folder, out)
    np.savez(args[1], **{k: np.asarray(v) for k, v in out.items()})


main()

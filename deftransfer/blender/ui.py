"""The panel in the 3D view's sidebar (N > deftransfer), the list of marker pairs and
the viewport overlay that draws the pairs as numbered points (not in background
mode: there is no viewport)."""

from __future__ import annotations

import textwrap

import bpy

from . import engine, install, props


def _wrapped(layout, context, text: str, icon: str = "NONE") -> None:
    """``text`` as labels of the width of the region (Blender's labels do not wrap)."""
    region = context.region
    scale = context.preferences.system.ui_scale if context.preferences else 1.0
    # About 7.6 pixels a character at scale 1 (Blender's interface font), less the icon's.
    width = max(20, int(((region.width if region else 600) - 50 * scale) / (7.6 * scale)))
    lines = textwrap.wrap(text, width, break_on_hyphens=False) or [""]
    column = layout.column(align=True)
    column.scale_y = 0.8  # the lines of one text, closer than separate labels
    for k, line in enumerate(lines):
        column.label(text=line, icon=icon if k == 0 else "BLANK1")


def status(context) -> engine.EngineStatus:
    """Which engine the preferences give now (kept a moment: the panel redraws often)."""
    prefs = props.preferences(context)
    return engine.cached_status(prefs.engine if prefs else "AUTO",
                                prefs.executable if prefs else "")


def draw_engine(layout, context, *, full: bool = False) -> None:
    """Which engine computes, or what is missing and the button that fixes it; an
    install's progress and its result: ``full`` (the add-on's preferences) the whole
    line, else (the narrow panel) what failed, the engine's line saying what worked."""
    now = status(context)
    box = layout.box()
    box.alert = not now.ready
    _wrapped(box, context, now.text if full else now.brief,
             "CHECKMARK" if now.ready else "ERROR")
    progress = install.progress
    if progress.running:
        _wrapped(box, context, f"Installing: {progress.line}", "TIME")
        return
    folder_there = install.site_folder(bpy.utils.user_resource("SCRIPTS")).is_dir()
    if now.engine != "LIBRARY" or folder_there:
        row = box.row(align=True)
        row.operator("deftransfer.install_solver", icon="IMPORT",
                     text="Reinstall" if folder_there else "Install SciPy")
        if folder_there:
            row.operator("deftransfer.uninstall_solver", icon="TRASH")
    if progress.result and (full or progress.failed):  # what worked: the engine's line
        text = progress.result
        if not full and progress.failed:
            text = (text.split("; run by hand")[0] + " (the command to run by hand: in the "
                    "add-on's preferences)")
        _wrapped(box, context, text, "ERROR" if progress.failed else "INFO")


class DEFTRANSFER_UL_markers(bpy.types.UIList):
    """One row per marker pair: its number, its source vertex -> its target vertex (the
    selected pair's are edited below the list)."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_property,
                  index=0, flt_flag=0):
        row = layout.split(factor=0.2)
        row.label(text=f"{index}")
        row.label(text=f"{item.source_vertex}  \u2192  {item.target_vertex}")


class DEFTRANSFER_PT_panel(bpy.types.Panel):
    """Source, target, marker pairs and the transfers."""

    bl_label = "deftransfer"
    bl_idname = "DEFTRANSFER_PT_panel"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "deftransfer"

    def draw(self, context):
        settings = context.scene.deftransfer
        layout = self.layout
        col = layout.column(align=True)
        col.prop(settings, "source")
        col.prop(settings, "target")
        layout.label(text=f"Marker pairs ({len(settings.markers)})")
        row = layout.row()
        row.template_list("DEFTRANSFER_UL_markers", "", settings, "markers", settings,
                          "active_marker", rows=5)
        side = row.column(align=True)
        side.operator("deftransfer.add_pair", text="", icon="ADD")
        side.operator("deftransfer.remove_pair", text="", icon="REMOVE")
        side.separator()
        side.operator("deftransfer.mirror_pairs", text="", icon="MOD_MIRROR")
        if 0 <= settings.active_marker < len(settings.markers):
            pair = settings.markers[settings.active_marker]
            col = layout.column(align=True)
            col.prop(pair, "source_vertex")
            col.prop(pair, "target_vertex")
        row = layout.row(align=True)
        row.operator("deftransfer.load_markers", text="Load", icon="FILE_FOLDER")
        row.operator("deftransfer.save_markers", text="Save", icon="FILE_TICK")
        layout.prop(settings, "show_markers")
        layout.separator()
        draw_engine(layout, context)  # before Transfer: what computes, or what is missing
        transfers = layout.column()
        transfers.enabled = status(context).ready
        transfers.operator("deftransfer.transfer_shape_keys", icon="SHAPEKEY_DATA")
        col = transfers.column(align=True)
        col.prop(settings, "cache_folder", text="PC2")
        op = col.operator("deftransfer.transfer_animation", icon="MOD_MESHDEFORM")
        op.frame_start, op.frame_end = context.scene.frame_start, context.scene.frame_end


# The overlay -------------------------------------------------------------------------

_SOURCE_COLOUR, _TARGET_COLOUR = (1.0, 0.45, 0.1, 1.0), (0.1, 0.7, 1.0, 1.0)
_handles: list = []


def _marker_points(context) -> list[tuple[list, tuple, object]]:
    """``(world positions, colour, object)`` of each end of the pairs to draw."""
    settings = getattr(context.scene, "deftransfer", None)
    if settings is None or not settings.show_markers or not len(settings.markers):
        return []
    M = props.marker_array(settings)
    out = []
    for obj, column, colour in ((settings.source, 0, _SOURCE_COLOUR),
                                (settings.target, 1, _TARGET_COLOUR)):
        if obj is None or obj.type != "MESH" or not obj.visible_get():
            continue
        n = len(obj.data.vertices)
        idx = M[:, column]
        ok = (idx >= 0) & (idx < n)
        matrix = obj.matrix_world
        points = [matrix @ obj.data.vertices[int(i)].co if good else None
                  for i, good in zip(idx, ok, strict=True)]
        out.append((points, colour, obj))
    return out


def _draw_points() -> None:
    import gpu
    from gpu_extras.batch import batch_for_shader

    try:
        shader = gpu.shader.from_builtin("POINT_UNIFORM_COLOR")
    except ValueError:  # Blender before 4.0
        shader = gpu.shader.from_builtin("3D_UNIFORM_COLOR")
    gpu.state.point_size_set(8.0)
    gpu.state.depth_test_set("NONE")
    settings = bpy.context.scene.deftransfer
    active = []
    for points, colour, _ in _marker_points(bpy.context):
        coords = [tuple(p) for p in points if p is not None]
        if coords:
            batch = batch_for_shader(shader, "POINTS", {"pos": coords})
            shader.uniform_float("color", colour)
            batch.draw(shader)
        if 0 <= settings.active_marker < len(points) and points[settings.active_marker]:
            active.append(tuple(points[settings.active_marker]))
    if active:  # the selected pair: larger, white
        gpu.state.point_size_set(14.0)
        shader.uniform_float("color", (1.0, 1.0, 1.0, 1.0))
        batch_for_shader(shader, "POINTS", {"pos": active}).draw(shader)
    gpu.state.point_size_set(1.0)


def _draw_numbers() -> None:
    import blf
    from bpy_extras.view3d_utils import location_3d_to_region_2d

    context = bpy.context
    region, view = context.region, context.region_data
    if region is None or view is None:
        return
    font = 0
    try:
        blf.size(font, 14)
    except TypeError:  # Blender before 4.0 also wants the dpi
        blf.size(font, 14, 72)
    for points, colour, _ in _marker_points(context):
        blf.color(font, *colour)
        for k, p in enumerate(points):
            xy = None if p is None else location_3d_to_region_2d(region, view, p)
            if xy is not None:
                blf.position(font, xy.x + 6, xy.y + 6, 0)
                blf.draw(font, str(k))


def register() -> None:
    bpy.utils.register_class(DEFTRANSFER_UL_markers)
    bpy.utils.register_class(DEFTRANSFER_PT_panel)
    if not bpy.app.background:
        space = bpy.types.SpaceView3D
        _handles.append(space.draw_handler_add(_draw_points, (), "WINDOW", "POST_VIEW"))
        _handles.append(space.draw_handler_add(_draw_numbers, (), "WINDOW", "POST_PIXEL"))


def unregister() -> None:
    while _handles:
        bpy.types.SpaceView3D.draw_handler_remove(_handles.pop(), "WINDOW")
    bpy.utils.unregister_class(DEFTRANSFER_PT_panel)
    bpy.utils.unregister_class(DEFTRANSFER_UL_markers)

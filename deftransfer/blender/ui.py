"""The panel in the 3D view's sidebar (N > deftransfer), the list of marker pairs and
the viewport overlay that draws the pairs as numbered points (not in background
mode: there is no viewport)."""

from __future__ import annotations

import bpy

from . import engine, engine_box, option_properties, props


def status(context) -> engine.EngineStatus:
    """Which engine the preferences give now (kept a moment: the panel redraws often)."""
    return engine_box.status(props.preferences(context))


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
        draw_options(layout, settings)
        layout.separator()
        # Before Transfer: what computes, or what is missing and the button that fixes it.
        engine_box.draw_engine(layout, context, props.preferences(context))
        transfers = layout.column()
        transfers.enabled = status(context).ready
        transfers.operator("deftransfer.transfer_shape_keys", icon="SHAPEKEY_DATA")
        col = transfers.column(align=True)
        col.prop(settings, "cache_folder", text="PC2")
        op = col.operator("deftransfer.transfer_animation", icon="MOD_MESHDEFORM")
        op.frame_start, op.frame_end = context.scene.frame_start, context.scene.frame_end
        # (on the active mesh, from a marker file of the template's landmarks)
        transfers.separator()
        transfers.operator("deftransfer.arkit_shapes", icon="USER")


def draw_options(layout, settings) -> None:
    """The collapsible "Options" box: a row per option of
    :func:`option_properties.addon_properties`, by group (the correspondence's, then the
    constraints), named as the CLI's flags."""
    box = layout.box()
    box.prop(settings, "show_options", emboss=False,
             icon="TRIA_DOWN" if settings.show_options else "TRIA_RIGHT")
    if not settings.show_options:
        return
    titles = {"Settings": "Correspondence", "Constraints": "Constraints"}
    group = None
    col = box.column(align=True)
    for p in option_properties.addon_properties():
        if p.group is not group:
            group = p.group
            col.label(text=titles.get(group.__name__, group.__name__))
        col.prop(settings.options, p.name)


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

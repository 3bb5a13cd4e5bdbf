"""The add-on's data: ``scene.deftransfer`` (source, target, marker pairs, and the
transfer's options, ``scene.deftransfer.options``, made from their declarations: see
:mod:`.option_properties`) and its preferences (which engine computes)."""

from __future__ import annotations

import bpy
import numpy as np
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from . import engine_box, option_properties


def is_mesh(self, obj) -> bool:
    return obj.type == "MESH"


def marker_array(settings) -> np.ndarray:
    """The pairs of ``scene.deftransfer`` as a (k, 2) int64 array (source, target)."""
    k = len(settings.markers)
    M = np.empty((k, 2), np.int64)
    for column, name in enumerate(("source_vertex", "target_vertex")):
        values = np.empty(k, np.int32)
        settings.markers.foreach_get(name, values)
        M[:, column] = values
    return M


def set_markers(settings, M: np.ndarray) -> None:
    """Replace the pairs of ``scene.deftransfer`` by ``M`` (k, 2)."""
    settings.markers.clear()
    for s, t in np.asarray(M, np.int64).reshape(-1, 2).tolist():
        pair = settings.markers.add()
        pair.source_vertex, pair.target_vertex = s, t
    settings.active_marker = max(0, min(settings.active_marker, len(settings.markers) - 1))


def selected_vertices(obj) -> np.ndarray:
    """The indices of the selected vertices of a mesh object (in edit mode too)."""
    if obj.mode == "EDIT":
        obj.update_from_editmode()
    selected = np.empty(len(obj.data.vertices), bool)
    obj.data.vertices.foreach_get("select", selected)
    return np.flatnonzero(selected)


def select_vertex(obj, index: int) -> None:
    """Make vertex ``index`` of ``obj`` its only selected (and, in edit mode, active) one."""
    if obj is None or obj.type != "MESH" or not 0 <= index < len(obj.data.vertices):
        return
    if obj.mode == "EDIT":
        import bmesh

        was = selected_vertices(obj)
        bm = bmesh.from_edit_mesh(obj.data)
        bm.verts.ensure_lookup_table()
        for i in was:  # only those: no loop over every vertex
            bm.verts[int(i)].select_set(False)
        bm.verts[index].select = True
        bm.select_history.clear()
        bm.select_history.add(bm.verts[index])
        bm.select_flush(False)
        bmesh.update_edit_mesh(obj.data)
        return
    me = obj.data
    me.vertices.foreach_set("select", np.zeros(len(me.vertices), bool))
    me.vertices[index].select = True


def _select_active_pair(settings, context) -> None:
    k = settings.active_marker
    if 0 <= k < len(settings.markers):
        pair = settings.markers[k]
        select_vertex(settings.source, pair.source_vertex)
        select_vertex(settings.target, pair.target_vertex)


class DeftransferPair(bpy.types.PropertyGroup):
    """One marker pair: a source vertex and the target vertex it corresponds to."""

    source_vertex: IntProperty(name="Source vertex", min=0,
                               description="Vertex index on the source mesh (0-based)")
    target_vertex: IntProperty(name="Target vertex", min=0,
                               description="Vertex index on the target mesh (0-based)")


def blender_property(p: option_properties.Property):
    """The Blender property of one option (see :class:`option_properties.Property`)."""
    common = dict(name=p.label, description=p.description)
    if p.kind == "bool":
        return BoolProperty(default=p.default, **common)
    if p.kind == "int":
        return IntProperty(default=p.default, **common,
                           **({} if p.minimum is None else {"min": p.minimum}))
    if p.kind == "float":
        return FloatProperty(default=p.default, precision=4, **common)
    if p.kind == "enum":
        return EnumProperty(items=[(v, v, "") for v in p.items], default=p.default, **common)
    if p.kind == "switch":
        said = {option_properties.DEFAULT: "Default", option_properties.ON: "On",
                option_properties.OFF: "Off"}
        return EnumProperty(items=[(v, said[v], "") for v in p.items], default=p.default,
                            **common)
    return StringProperty(default=p.default, **common)


#: ``scene.deftransfer.options``: a property per option of :mod:`.option_properties`,
#: made from the declarations when the add-on loads.
DeftransferOptions = type("DeftransferOptions", (bpy.types.PropertyGroup,), {
    "__doc__": "The transfer's options, as the CLI's flags of the same names",
    "__annotations__": {p.name: blender_property(p)
                        for p in option_properties.addon_properties()},
})


def options_of(settings):
    """The Settings and Constraints the panel's options say (a ConfigError names a
    wrong one)."""
    values = settings.options
    return option_properties.options_from(
        {p.name: getattr(values, p.name) for p in option_properties.addon_properties()})


class DeftransferSettings(bpy.types.PropertyGroup):
    """``scene.deftransfer``: what the panel edits."""

    source: PointerProperty(name="Source", type=bpy.types.Object, poll=is_mesh,
                            description="The mesh whose shape keys or animation are transferred")
    target: PointerProperty(name="Target", type=bpy.types.Object, poll=is_mesh,
                            description="The mesh that receives them")
    markers: CollectionProperty(name="Markers", type=DeftransferPair)
    active_marker: IntProperty(name="Active pair", default=0, update=_select_active_pair,
                               description="Selecting a pair selects both its vertices")
    show_markers: BoolProperty(name="Show markers", default=True,
                               description="Draw the marker pairs in the viewport, numbered")
    cache_folder: StringProperty(
        name="Point cache folder", subtype="DIR_PATH", default="",
        description="Where Transfer Animation writes its PC2 (empty: beside the .blend file)")
    options: PointerProperty(name="Options", type=DeftransferOptions)
    show_options: BoolProperty(name="Options", default=False,
                               description="Show the transfer's options")


class DeftransferPreferences(bpy.types.AddonPreferences):
    """Which engine computes: the library in Blender's Python, or an executable."""

    bl_idname = __package__

    engine: EnumProperty(
        name="Engine", default="AUTO",
        items=[("AUTO", "Automatic", "The deftransfer library when Blender's Python can run "
                "it, else the executable"),
               ("LIBRARY", "Library", "The deftransfer library in Blender's Python (needs "
                "SciPy there)"),
               ("EXECUTABLE", "Executable", "A deftransfer executable, with files in a "
                "temporary folder")])
    executable: StringProperty(
        name="deftransfer executable", subtype="FILE_PATH", default="",
        description="The deftransfer command to run (empty: the one on PATH, else in an "
                    "active venv, pipx's or uv's folders or a venv in the home folder)")

    def draw(self, context) -> None:
        self.layout.prop(self, "engine")
        self.layout.prop(self, "executable")
        engine_box.draw_engine(self.layout, context, self, full=True)


def preferences(context):
    """The add-on's preferences, or None when it was registered without being enabled as
    an add-on (scripts calling :func:`deftransfer.blender.register`)."""
    addon = context.preferences.addons.get(__package__)
    return None if addon is None else addon.preferences


CLASSES = (DeftransferPair, DeftransferOptions, DeftransferSettings, DeftransferPreferences)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.deftransfer = PointerProperty(type=DeftransferSettings)


def unregister() -> None:
    del bpy.types.Scene.deftransfer
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)

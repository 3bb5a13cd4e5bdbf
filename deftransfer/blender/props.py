"""The add-on's data: ``scene.deftransfer`` (source, target, marker pairs) and its
preferences (which engine computes)."""

from __future__ import annotations

import bpy
import numpy as np
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from . import engine_box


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


CLASSES = (DeftransferPair, DeftransferSettings, DeftransferPreferences)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.deftransfer = PointerProperty(type=DeftransferSettings)


def unregister() -> None:
    del bpy.types.Scene.deftransfer
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)

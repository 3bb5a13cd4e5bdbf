"""Wavefront OBJ: meshes and poses in (:mod:`.read`), results written in the target
file's own layout (:mod:`.write`).

=============  ======================================================================
``records``    the file as lines (encodings, continued lines, inline comments), its
               statements' numbers and face corners, parsed with numpy
``read``       :func:`read_obj`, :func:`reread_obj`, :func:`read_obj_pose`: meshes,
               parts (``o``/``g``/``usemtl``) and poses
``surface``    :class:`ObjExtra` (the file's lines) and its UVs and materials
``write``      :func:`obj_bytes`, the streamed ``obj`` results
=============  ======================================================================
"""

from __future__ import annotations

from ...geometry import fan_corners, recomputed_normals
from .read import obj_facts, obj_polygon_arrays, obj_poses, read_obj, read_obj_pose, reread_obj
from .surface import ObjExtra, ObjSurface, obj_surface
from .write import (
    SIGNIFICANT_DIGITS,
    obj_bytes,
    obj_files,
    obj_sink,
    result_header,
    result_target,
    with_materials_for,
    with_mtllib_renamed,
)

__all__ = [
    "SIGNIFICANT_DIGITS",
    "ObjExtra",
    "ObjSurface",
    "fan_corners",
    "obj_bytes",
    "obj_facts",
    "obj_files",
    "obj_polygon_arrays",
    "obj_poses",
    "obj_sink",
    "obj_surface",
    "read_obj",
    "read_obj_pose",
    "recomputed_normals",
    "reread_obj",
    "result_header",
    "result_target",
    "with_materials_for",
    "with_mtllib_renamed",
]

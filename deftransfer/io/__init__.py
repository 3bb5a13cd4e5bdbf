"""File formats: every file deftransfer reads or writes is parsed or made here (as
bytes: writing them into an output folder is :mod:`deftransfer.output`'s).

Everything returned is plain numpy arrays, a :class:`~deftransfer.mesh.Mesh`, or
small frozen dataclasses; every problem is raised as a :mod:`deftransfer.errors`
kind whose message names the file and the entry.

=========================  =====================================================
``files``                  reading bytes and YAML with errors that name the file
``obj``                    OBJ meshes (reader, layout-keeping writer, parts, wild syntax)
``markers``                marker files and lists
``config``                 job configs and YAML settings files
``correspondence_file``    the ``correspondence.npz`` format
``npz``                    deterministic ``.npz`` archives; the ``npz`` poses format
``gltf``                   glTF 2.0 (.glb, .gltf): scenes as meshes of parts (node
                           transforms, skins, extensions), morph targets, weights
                           animation, materials
``pointcache``             the ``pc2`` and ``mdd`` point caches
``fbx``, ``fbx_scene``      FBX in (ufbx, an extra, in a child process): meshes, blend shapes
``usd``                    USD stages (usd-core, an extra): the target with blend shapes
                           or a clip out; meshes (as parts) and poses in
``frames``                 poses read lazily (a chunk of frames at a time)
``sinks``                  the streaming writers' interface (a chunk of poses at a time)
``mtl``                    material libraries (base colours)
``registry``               the table of result and pose formats by name (imports the
                           format modules; none of them imports it)
=========================  =====================================================

This package only re-exports the modules' public names, each module imported when one
of its names is first used (``from deftransfer.io import read_obj`` imports the OBJ
reader, not glTF's): importing it registers nothing and runs nothing.
"""

from __future__ import annotations

from ..lazy import lazy_attributes

#: Each module (relative to this package) -> the public names it defines.
_MODULES = {
    "..mesh": (
        "DEFAULT_FPS", "Mesh", "Parts", "Polygons", "PoseHeader", "PoseSet",
        "Surface", "mesh_from_arrays",
    ),
    ".config": (
        "Config", "read_config", "read_yaml_mapping",
    ),
    ".correspondence_file": (
        "ARRAYS", "CORRESPONDENCE_NAME", "FORMAT", "FORMAT_VERSION",
        "StoredCorrespondence", "correspondence_bytes", "correspondence_meta",
        "correspondence_target", "load_correspondence", "stored_correspondence",
    ),
    ".fbx": (
        "fbx_poses", "read_fbx", "reread_fbx",
    ),
    ".frames": (
        "Frames",
    ),
    ".gltf": (
        "glb_bytes", "glb_poses", "gltf_poses", "read_glb", "read_gltf", "reread_glb",
    ),
    ".markers": (
        "markers_yaml", "parse_markers", "read_markers",
    ),
    ".mtl": (
        "read_mtl",
    ),
    ".npz": (
        "npz_bytes", "npz_pose_bytes", "npz_poses",
    ),
    ".obj": (
        "SIGNIFICANT_DIGITS", "ObjSurface", "obj_bytes", "obj_polygon_arrays",
        "obj_surface", "read_obj", "read_obj_pose", "recomputed_normals",
        "reread_obj", "result_header", "result_target", "with_materials_for",
        "with_mtllib_renamed",
    ),
    ".pointcache": (
        "mdd_bytes", "mdd_poses", "pc2_bytes", "pc2_poses",
    ),
    ".registry": (
        "DEFAULT_FORMAT", "FORMATS", "Format", "mesh_facts", "mesh_format",
        "mesh_objects", "opener", "output_format", "output_formats", "pose_format",
        "read_mesh", "register", "reread_mesh",
    ),
    ".rename_file": (
        "read_rename",
    ),
    ".sinks": (
        "Sink",
    ),
    ".usd": (
        "read_usd", "reread_usd", "usd_poses",
    ),
}

#: Names kept for old callers -> (module, the name there).
_ALIASES = {
    "obj_layout": (".obj", "obj_polygon_arrays"),  # its name before ``io`` became a package
}

__all__ = [
    "ARRAYS",
    "CORRESPONDENCE_NAME",
    "Config",
    "DEFAULT_FORMAT",
    "DEFAULT_FPS",
    "FORMAT",
    "FORMATS",
    "FORMAT_VERSION",
    "Format",
    "Mesh",
    "Parts",
    "Polygons",
    "ObjSurface",
    "PoseHeader",
    "PoseSet",
    "Frames",
    "Sink",
    "Surface",
    "opener",
    "SIGNIFICANT_DIGITS",
    "StoredCorrespondence",
    "correspondence_bytes",
    "correspondence_meta",
    "correspondence_target",
    "fbx_poses",
    "glb_bytes",
    "glb_poses",
    "gltf_poses",
    "load_correspondence",
    "markers_yaml",
    "mdd_bytes",
    "mdd_poses",
    "mesh_facts",
    "mesh_format",
    "mesh_objects",
    "mesh_from_arrays",
    "npz_bytes",
    "npz_pose_bytes",
    "npz_poses",
    "obj_bytes",
    "obj_layout",
    "obj_polygon_arrays",
    "obj_surface",
    "output_format",
    "output_formats",
    "parse_markers",
    "pc2_bytes",
    "pc2_poses",
    "pose_format",
    "read_config",
    "read_fbx",
    "read_glb",
    "read_gltf",
    "read_markers",
    "read_rename",
    "read_mesh",
    "read_mtl",
    "read_obj",
    "read_obj_pose",
    "read_yaml_mapping",
    "recomputed_normals",
    "register",
    "reread_fbx",
    "reread_glb",
    "reread_mesh",
    "reread_obj",
    "read_usd",
    "reread_usd",
    "usd_poses",
    "result_header",
    "result_target",
    "stored_correspondence",
    "with_materials_for",
    "with_mtllib_renamed",
]


__getattr__, __dir__ = lazy_attributes(__name__, globals(), _MODULES, _ALIASES)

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

This package only re-exports the modules' public names: importing it registers
nothing and runs nothing.
"""

from __future__ import annotations

from ..mesh import (
    DEFAULT_FPS,
    Mesh,
    Parts,
    Polygons,
    PoseHeader,
    PoseSet,
    Surface,
    mesh_from_arrays,
)
from .config import Config, read_config, read_yaml_mapping
from .correspondence_file import (
    ARRAYS,
    CORRESPONDENCE_NAME,
    FORMAT,
    FORMAT_VERSION,
    StoredCorrespondence,
    correspondence_bytes,
    correspondence_meta,
    correspondence_target,
    load_correspondence,
    stored_correspondence,
)
from .fbx import fbx_poses, read_fbx, reread_fbx
from .frames import Frames
from .gltf import glb_bytes, glb_poses, gltf_poses, read_glb, read_gltf, reread_glb
from .markers import markers_yaml, parse_markers, read_markers
from .mtl import read_mtl
from .npz import npz_bytes, npz_pose_bytes, npz_poses
from .obj import (
    SIGNIFICANT_DIGITS,
    ObjSurface,
    obj_bytes,
    obj_polygon_arrays,
    obj_surface,
    read_obj,
    read_obj_pose,
    recomputed_normals,
    reread_obj,
    result_header,
    result_target,
    with_materials_for,
    with_mtllib_renamed,
)
from .pointcache import mdd_bytes, mdd_poses, pc2_bytes, pc2_poses
from .registry import (
    DEFAULT_FORMAT,
    FORMATS,
    Format,
    mesh_facts,
    mesh_format,
    mesh_objects,
    opener,
    output_format,
    output_formats,
    pose_format,
    read_mesh,
    register,
    reread_mesh,
)
from .rename_file import read_rename
from .sinks import Sink
from .usd import read_usd, reread_usd, usd_poses

#: The name this function had before ``io`` became a package.
obj_layout = obj_polygon_arrays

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

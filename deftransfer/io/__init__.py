"""Files in and out: every file deftransfer reads or writes is parsed or made here.

Everything returned is plain numpy arrays or small frozen dataclasses; every
problem is raised as a :mod:`deftransfer.errors` kind whose message names the
file and the entry.

=========================  =====================================================
``atomic``                 atomic writes and all-or-nothing :class:`Staging`
``files``                  reading bytes and YAML with errors that name the file
``obj``                    OBJ meshes (reader, layout-keeping writer)
``markers``                marker files and lists
``config``                 job configs and YAML settings files
``correspondence_file``    the ``correspondence.npz`` format
``npz``                    deterministic ``.npz`` archives
``formats``                the registry of result and pose formats by name
=========================  =====================================================
"""

from __future__ import annotations

from .atomic import Staging, atomic_path, write_bytes_atomic, write_text_atomic
from .config import Config, read_config, read_yaml_mapping
from .correspondence_file import (
    ARRAYS,
    CORRESPONDENCE_NAME,
    FORMAT,
    FORMAT_VERSION,
    StoredCorrespondence,
    correspondence_bytes,
    correspondence_meta,
    load_correspondence,
    stored_correspondence,
)
from .formats import DEFAULT_FORMAT, Format, PoseSet, output_format, pose_format, register
from .markers import parse_markers, read_markers
from .npz import npz_bytes
from .obj import (
    SIGNIFICANT_DIGITS,
    ObjLayout,
    ObjMesh,
    mesh_from_arrays,
    obj_bytes,
    obj_polygon_arrays,
    read_obj,
    read_obj_pose,
    recomputed_normals,
    reread_obj,
    write_obj,
)

#: The name this function had before ``io`` became a package.
obj_layout = obj_polygon_arrays

__all__ = [
    "ARRAYS",
    "CORRESPONDENCE_NAME",
    "DEFAULT_FORMAT",
    "FORMAT",
    "FORMAT_VERSION",
    "SIGNIFICANT_DIGITS",
    "Config",
    "Format",
    "ObjLayout",
    "ObjMesh",
    "PoseSet",
    "Staging",
    "StoredCorrespondence",
    "atomic_path",
    "correspondence_bytes",
    "correspondence_meta",
    "load_correspondence",
    "mesh_from_arrays",
    "npz_bytes",
    "obj_bytes",
    "obj_layout",
    "obj_polygon_arrays",
    "output_format",
    "parse_markers",
    "pose_format",
    "read_config",
    "read_markers",
    "read_obj",
    "read_obj_pose",
    "read_yaml_mapping",
    "recomputed_normals",
    "register",
    "reread_obj",
    "stored_correspondence",
    "write_bytes_atomic",
    "write_obj",
    "write_text_atomic",
]

"""USD (``.usd``, ``.usdc``, ``.usda``, ``.usdz``): the target in every pose out, meshes
and poses in, through Pixar's own library (the optional extra ``usd``: usd-core, ``pxr``).

What is written (:func:`usd_sink`), one stage per result:

* the target mesh (``UsdGeomMesh``) in its file's polygons and vertex order, with its
  UVs (``primvars:st``, face-varying, indexed), its normals (the OBJ's own normal
  layout, face-varying, where it has ``vn`` records and the poses are a clip; else
  smooth vertex normals) and one ``UsdGeomSubset`` per material (family
  ``materialBind``) bound to a ``UsdPreviewSurface`` material of the ``.mtl``'s base
  colour (``Kd``, ``d``), as the glb writer carries them;
* for shapes (blendshapes, ``fps=None``), a ``UsdSkelBlendShape`` per pose, named as
  the pose (the prim name made a valid identifier; the binding's ``skel:blendShapes``
  keeps the name as given), its ``offsets`` and ``normalOffsets`` sparse
  (``pointIndices``) where the shape moves only part of the mesh, bound to the mesh by
  ``UsdSkelBindingAPI`` with a one-joint skeleton and a ``SkelAnimation`` of zero
  weights, all inside a ``SkelRoot`` (the stage's default prim);
* for a clip, the mesh's ``points`` (and normals, and extent) as time samples, pose
  ``k`` (from 1) at time code ``k``, ``timeCodesPerSecond`` = fps;
* the stage's ``upAxis`` and ``metersPerUnit`` from the target's file (a USD target's
  own; Y-up metres for OBJ and glb, whose conventions they are).

A clip is written to a scratch crate file saved every chunk of poses: a crate layer
saved again appends its new samples and lets the saved ones go, so memory stays flat in
the number of frames for ``usd``, ``usdc`` and ``usdz`` (a stored zip made here, the
crate file 64-byte aligned as the usdz rules say). A ``usda`` stage is text written
whole by usd-core, in memory.

The readers (:func:`read_usd`, :func:`usd_poses`) take every mesh of a stage's
default prim (else of the whole stage), in the stage's own frame (every prim's
transform applied) as one mesh of many parts named by prim, polygons fan-triangulated;
the poses are its blend shapes at full weight, else its ``points`` time samples.

The package: :mod:`.library` (usd-core, imported on first use), :mod:`.write` (the
sink) and :mod:`.read` (meshes and poses).
"""

from .library import SUFFIXES, pxr_modules
from .read import read_usd, reread_usd, usd_poses
from .write import usd_files, usd_opener

__all__ = ["SUFFIXES", "pxr_modules", "read_usd", "reread_usd", "usd_files", "usd_opener",
           "usd_poses"]

"""glTF 2.0, binary (``.glb``) and JSON (``.gltf``): meshes and poses in, the target with
one morph target per pose out (docs/formats.md, "glb" and "glTF as a mesh").

==============  ===========================================================================
``asset``       the document and its buffers (glb chunk, ``.bin`` files, ``data:`` URIs),
                URIs kept inside the asset's folder, extensions checked by name
``accessors``   accessors as arrays: strides, normalized and integer components
                (``KHR_mesh_quantization``), sparse, meshopt and Draco (optional extras)
``scene``       node transforms, skins in their bind pose, one mesh node's primitives
``read``        :func:`read_gltf` (a scene as one mesh of parts) and :func:`gltf_poses`
``describe``    what deftransfer reads of a file (``deftransfer inspect``)
``chunks``      a glb being written: binary chunk, header, weights animation
``write``       :func:`glb_sink` / :func:`glb_bytes`: the mesh with a morph target per pose
``template``    results for a glTF target, written into its own document
==============  ===========================================================================
"""

from __future__ import annotations

from .accessors import accessor
from .asset import GltfAsset, glb_chunks, read_asset
from .describe import gltf_facts
from .read import MATCH_TOLERANCE, gltf_objects, gltf_poses, read_gltf, reread_gltf, scene_mesh
from .scene import VERTEX_ATTRIBUTE, node_matrix, node_world_matrices, world_positions
from .template import GlbTemplate, glb_template, glb_template_bytes
from .write import glb_bytes, glb_files, glb_sink

#: The names these had when only ``.glb`` files were read.
read_glb, glb_poses, reread_glb = read_gltf, gltf_poses, reread_gltf

__all__ = [
    "GlbTemplate",
    "GltfAsset",
    "MATCH_TOLERANCE",
    "VERTEX_ATTRIBUTE",
    "accessor",
    "glb_bytes",
    "glb_chunks",
    "glb_files",
    "glb_poses",
    "glb_sink",
    "glb_template",
    "glb_template_bytes",
    "gltf_facts",
    "gltf_objects",
    "gltf_poses",
    "node_matrix",
    "node_world_matrices",
    "read_asset",
    "read_glb",
    "read_gltf",
    "reread_glb",
    "reread_gltf",
    "scene_mesh",
    "world_positions",
]

"""What ufbx reads of an FBX file, as arrays: run as a child process by :mod:`.fbx`.

``python fbx_scene.py FILE.fbx OUT.npz`` loads the file with ufbx (Y-up, right-handed,
metres: the file's axes and unit scale converted), and saves for every mesh node, in
scene order, ``<k>_name`` (the node's name), ``<k>_V`` (its control points in the world
frame: the node's geometry-to-world transform applied), ``<k>_sizes`` and
``<k>_corners`` (its polygons' corner counts and control-point indices, wound
counter-clockwise in the world frame), and ``<k>_shape_names`` / ``<k>_shapes`` (its
blend shape channels at full weight: (s, n, 3) world positions). It exits with
``os._exit`` once the file is saved, and the scene is never freed: the bindings (ufbx 0.0.5) crash
(a segmentation fault) when a scene is freed before the Python objects of its nodes and
meshes, as at a function's return or the interpreter's exit.

A problem ufbx reports is printed as one line on stderr with exit status 2; this module
imports nothing of deftransfer, so the child starts in a fraction of a second.
"""

from __future__ import annotations

import gc
import os
import sys

import numpy as np


def _matrix(M) -> np.ndarray:
    """A ufbx Matrix (four columns) as a (3, 4) array."""
    return np.array([[c.x, c.y, c.z] for c in (M.c0, M.c1, M.c2, M.c3)], np.float64).T


def _full_weight(channel):
    """The channel's shape at full weight (the keyframe of target weight 1, else the last)."""
    frames = list(channel.keyframes)
    for key in frames:
        if abs(key.target_weight - 1.0) < 1e-9:
            return key.shape
    return frames[-1].shape if frames else channel.target_shape


#: Scenes kept alive until the process ends: the bindings crash (a segmentation fault)
#: when a scene is freed before the Python objects of its elements.
_KEPT: list = []


def scene_arrays(path: str) -> dict[str, np.ndarray]:
    import ufbx

    axis = ufbx.CoordinateAxis
    scene = ufbx.load_file(path, target_axes=ufbx.CoordinateAxes(
        axis.POSITIVE_X, axis.POSITIVE_Y, axis.POSITIVE_Z), target_unit_meters=1.0,
        space_conversion=ufbx.SpaceConversion.MODIFY_GEOMETRY)
    _KEPT.append(scene)
    out: dict[str, np.ndarray] = {}
    k = 0
    for node in scene.nodes:
        mesh = node.mesh
        if mesh is None or not len(mesh.vertices):
            continue
        A = _matrix(node.geometry_to_world)
        L, t = A[:, :3], A[:, 3]
        V = np.asarray(mesh.vertices, np.float64).reshape(-1, 3)
        faces = np.asarray(mesh.faces, np.int64).reshape(-1, 2)
        corners = np.asarray(mesh.vertex_indices, np.int64)
        keep = faces[:, 1] >= 3  # points and lines add no triangles
        sizes = faces[keep, 1]
        first = np.r_[0, np.cumsum(sizes)[:-1]]
        corners = corners[np.repeat(faces[keep, 0] - first, sizes) + np.arange(sizes.sum())]
        if np.linalg.det(L) < 0:  # a mirroring transform: keep the faces facing out
            offsets = np.r_[0, np.cumsum(sizes)[:-1]]
            within = np.arange(len(corners)) - np.repeat(offsets, sizes)
            flipped = np.where(within == 0, 0, np.repeat(sizes, sizes) - within)
            corners = corners[np.repeat(offsets, sizes) + flipped]
        names, shapes = [], []
        _KEPT.extend((node, mesh))
        for deformer in mesh.blend_deformers:
            for channel in deformer.channels:
                shape = _full_weight(channel)
                _KEPT.extend((deformer, channel, shape))
                X = V.copy()
                if shape is not None and shape.num_offsets:
                    rows = np.asarray(shape.offset_vertices, np.int64)
                    X[rows] += np.asarray(shape.position_offsets, np.float64).reshape(-1, 3)
                names.append(channel.name)
                shapes.append(X @ L.T + t)
        out[f"{k}_name"] = np.array(node.name)
        out[f"{k}_V"] = V @ L.T + t
        out[f"{k}_sizes"] = sizes
        out[f"{k}_corners"] = corners
        out[f"{k}_shape_names"] = np.array(names, dtype=str)
        out[f"{k}_shapes"] = np.array(shapes).reshape(len(names), len(V), 3)
        k += 1
    out["count"] = np.array(k)
    return out


def main(argv: list[str]) -> None:
    path, target = argv
    # Nor may the cyclic garbage collector free any of them: in a fresh environment the
    # imports of np.savez (no bytecode cached yet) set it off, and ufbx's objects then
    # crash in their deallocation (seen in a new venv; the process ends with os._exit).
    gc.disable()
    try:
        arrays = scene_arrays(path)
    except Exception as err:  # ufbx's own error (a damaged file): one line for the parent
        sys.stderr.write((" ".join(str(err).split()) or type(err).__name__) + "\n")
        sys.stderr.flush()
        os._exit(2)
    with open(target, "wb") as fh:
        np.savez(fh, **arrays)
    sys.stdout.flush()
    os._exit(0)


if __name__ == "__main__":
    main(sys.argv[1:])

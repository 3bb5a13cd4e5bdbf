"""The one checker of arrays entering the library: meshes, markers, poses, and the pages'
vertices, faces, index pairs and frame."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import icosphere

from deftransfer.errors import CorrespondenceError, MarkerError, MeshError, PoseError
from deftransfer.validate import (
    checked_faces,
    checked_index_pairs,
    checked_markers,
    checked_mesh,
    checked_pose,
    checked_poses,
    checked_rotation,
    checked_vertices,
)


def test_checked_mesh_names_the_mesh_and_what_is_wrong():
    V, F = icosphere(0)
    with pytest.raises(MeshError, match=r"source: face index 12 is out of range \(the mesh has "
                       r"12 vertices, indices are 0-based\)"):
        checked_mesh(V, np.vstack([F, [[0, 1, 12]]]), "source")
    with pytest.raises(MeshError, match=r"target: vertex 3 has a non-finite coordinate"):
        checked_mesh(np.where(np.arange(12)[:, None] == 3, np.nan, V), F, "target")
    with pytest.raises(MeshError, match=r"source: faces must be an \(m, 3\) array"):
        checked_mesh(V, F[:0], "source")


def test_checked_markers_names_the_side():
    with pytest.raises(MarkerError, match=r"m\.yml: markers\[1\]: target vertex 50 is out of "
                       r"range \(the target mesh has 50 vertices; indices are 0-based\)"):
        checked_markers([[0, 0], [1, 50]], n_source=100, n_target=50, where="m.yml: markers")
    with pytest.raises(MarkerError, match=r"markers\[0\]: source vertex 100 is out of range "
                       r"\(the source mesh has 100 vertices"):
        checked_markers([[100, 0]], n_source=100, n_target=50)


def test_checked_pose_names_the_pose():
    V, _ = icosphere(1)
    with pytest.raises(PoseError, match=r"walk\.obj: has 41 vertices, the source reference has "
                       r"42"):
        checked_pose(V[:-1], 42, "walk.obj")
    P = V.copy()
    P[7, 2] = np.nan
    with pytest.raises(PoseError, match=r"walk\.obj: vertex 7 has a non-finite coordinate"):
        checked_pose(P, 42, "walk.obj")


def test_checked_poses_names_the_first_bad_pose_and_vertex():
    V, _ = icosphere(1)
    poses = np.stack([V] * 4)
    poses[3, 2, 0] = np.inf
    poses[1, 9, 1] = np.nan
    poses[1, 30, 2] = np.nan
    with pytest.raises(PoseError, match=r"^pose 1: vertex 9 has a non-finite coordinate"):
        checked_poses(poses, 42)
    with pytest.raises(PoseError, match=r"^pose 0: has 41 vertices, the source reference has 42"):
        checked_poses(poses[:, :-1], 42)
    with pytest.raises(ValueError, match=r"poses must have shape \(P, n, 3\)"):
        checked_poses(V, 42)
    assert checked_poses(poses[:1].astype(np.float32), 42).dtype == np.float64


def test_vertices_are_cast_then_checked():
    V = checked_vertices([[0, 1, 2]], "V", np.float32)
    assert V.dtype == np.float32 and V.shape == (1, 3)
    with pytest.raises(MeshError, match=r"V: expected an \(n, 3\) array of positions, got shape "
                                        r"\(0,\)"):
        checked_vertices([], "V")
    with pytest.raises(MeshError, match="V: positions must be finite"):
        checked_vertices([[1e39, 0, 0]], "V", np.float32)  # beyond float32


def test_faces_must_be_integers_indexing_the_mesh():
    np.testing.assert_array_equal(checked_faces(np.array([[0, 1, 2]], np.uint16), 3, "F"),
                                  [[0, 1, 2]])
    with pytest.raises(MeshError, match=r"F: expected an \(m, 3\) integer array of triangles, "
                                        r"got float64 \(1, 3\)"):
        checked_faces(np.array([[0.0, 1, 2]]), 3, "F")
    with pytest.raises(MeshError, match=r"F: vertex index 3 is out of range \(the mesh has 3 "
                                        r"vertices; indices are 0-based\)"):
        checked_faces(np.array([[0, 1, 3]]), 3, "F")
    with pytest.raises(MeshError, match="vertex index -1"):
        checked_faces(np.array([[0, 1, -1]]), 3, "F")


def test_index_pairs_name_the_row_and_column():
    what = ("source vertex", "target vertex")
    assert checked_index_pairs(None, (3, 3), "markers", MarkerError, what).shape == (0, 2)
    with pytest.raises(MarkerError, match=r"markers\[1\]: target vertex 7 is out of range "
                                          r"\(target vertex indices are 0-based, below 5\)"):
        checked_index_pairs(np.array([[0, 0], [1, 7]]), (3, 5), "markers", MarkerError, what)
    with pytest.raises(CorrespondenceError, match=r"pairs: expected a \(k, 2\) integer array"):
        checked_index_pairs(np.zeros((2, 3), int), (3, 3), "pairs", CorrespondenceError, what)


def test_rotation_must_be_proper():
    assert checked_rotation(None, "frame") is None
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_array_equal(checked_rotation(R, "frame"), R)
    for bad in (np.diag([1.0, 1, -1]), 2 * np.eye(3), np.eye(2)):
        with pytest.raises(MeshError, match="frame: expected a 3 x 3 rotation matrix"):
            checked_rotation(bad, "frame")

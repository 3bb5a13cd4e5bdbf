"""The shared checker's array checks that the pages use (vertices, faces, index pairs, frame)."""

from __future__ import annotations

import numpy as np
import pytest

from deftransfer.errors import CorrespondenceError, MarkerError, MeshError
from deftransfer.validate import (
    checked_faces,
    checked_index_pairs,
    checked_rotation,
    checked_vertices,
)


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

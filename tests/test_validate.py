"""The one checker of arrays entering the library: meshes, markers, poses."""

import numpy as np
import pytest
from conftest import icosphere

from deftransfer.errors import MarkerError, MeshError, PoseError
from deftransfer.validate import checked_markers, checked_mesh, checked_pose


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

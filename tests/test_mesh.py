import numpy as np
import pytest
from helpers import QUAD_OBJ, write_obj_text

from deftransfer.errors import ConfigError
from deftransfer.io import read_obj
from deftransfer.mesh import Mesh, PoseSet, mesh_from_arrays


def test_a_mesh_from_arrays_has_no_file_layout(sphere):
    V, F = sphere
    mesh = mesh_from_arrays(V.astype(np.float32), F.astype(np.int32))
    assert mesh.V.dtype == np.float64 and mesh.F.dtype == np.int64
    assert mesh.polygons is None and mesh.extra is None
    assert mesh.path is None and mesh.n_normals == 0
    assert mesh.polygon_sizes.tolist() == [3] * len(F) and not mesh.has_polygons
    assert mesh.polygon_of_triangle.tolist() == list(range(len(F)))
    assert mesh.corner_vn.tolist() == [-1] * (3 * len(F))


def test_an_obj_mesh_keeps_its_file_layout(tmp_path):
    path = tmp_path / "cube.obj"
    path.write_text(QUAD_OBJ)
    mesh = read_obj(path)
    assert mesh.extra is not None and mesh.path == path
    assert mesh.polygon_sizes.tolist() == [4] * 6 and mesh.has_polygons
    assert mesh.polygon_of_triangle.tolist() == np.repeat(np.arange(6), 2).tolist()
    assert mesh.n_normals == 6 and mesh.corner_vn.tolist() == np.repeat(np.arange(6), 4).tolist()


def test_mesh_arguments_after_the_arrays_are_keywords(sphere):
    V, F = sphere
    with pytest.raises(TypeError):
        Mesh(V, F, None)  # path= must be named


def test_a_pose_set_checks_its_poses_names_and_rate(tmp_path, sphere):
    V, F = sphere
    mesh = read_obj(write_obj_text(tmp_path / "s.obj", V, F))
    with pytest.raises(ValueError, match=rf"V_poses has shape \(2, {len(V)}, 2\), expected "
                       rf"\(P, {len(V)}, 3\)"):
        PoseSet(mesh=mesh, V_poses=np.zeros((2, len(V), 2)), names=("a", "b"))
    with pytest.raises(ValueError, match=r"one name \(and comment\) per pose"):
        PoseSet(mesh=mesh, V_poses=np.stack([V, V]), names=("a",))
    with pytest.raises(ConfigError, match="the frame rate must be a positive number, not 0") as e:
        PoseSet(mesh=mesh, V_poses=V[None], names=("a",), fps=0)
    assert e.value.parameter == "fps"
    assert PoseSet(mesh=mesh, V_poses=V[None], names=("a",), fps=None).fps is None


def test_a_pose_header_is_a_pose_set_without_positions():
    from deftransfer.mesh import PoseHeader, PoseSet, mesh_from_arrays

    mesh = mesh_from_arrays(np.eye(3), [[0, 1, 2]])
    header = PoseSet(mesh=mesh, V_poses=np.stack([np.eye(3)] * 2), names=("a", "b"),
                     comments=("x", "y"), name="n", fps=12).header
    assert (header.names, header.comments, header.name, header.fps) == (
        ("a", "b"), ("x", "y"), "n", 12)
    with pytest.raises(ValueError, match="one name"):
        PoseHeader(mesh=mesh, names=("a",), comments=("x", "y"))
    with pytest.raises(ConfigError, match="positive"):
        PoseHeader(mesh=mesh, names=("a",), fps=-1)

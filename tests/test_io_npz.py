import numpy as np
import pytest
from conftest import bend, write_obj_text

from deftransfer.errors import PoseError
from deftransfer.io import PoseSet, npz_bytes, npz_pose_bytes, npz_poses, read_obj


def test_poses_round_trip_with_names(tmp_path, sphere):
    V, F = sphere
    mesh = read_obj(write_obj_text(tmp_path / "ball.obj", V, F))
    poses = PoseSet(mesh=mesh, V_poses=np.stack([bend(V, 0.5), bend(V, -1)]), names=("x", "y"))
    (tmp_path / "p.npz").write_bytes(npz_pose_bytes(poses))
    with np.load(tmp_path / "p.npz", allow_pickle=False) as z:  # what a Python user does
        assert z["names"].tolist() == ["x", "y"] and float(z["fps"]) == 30.0
        np.testing.assert_array_equal(z["F"], F)
    names, back = npz_poses(tmp_path / "p.npz", mesh)
    assert names == ["x", "y"]
    np.testing.assert_array_equal(back, poses.V_poses)


def test_an_archive_without_poses_is_refused(tmp_path, sphere):
    V, F = sphere
    mesh = read_obj(write_obj_text(tmp_path / "ball.obj", V, F))
    (tmp_path / "c.npz").write_bytes(npz_bytes(pairs=np.zeros((3, 2), int)))
    with pytest.raises(PoseError, match=r"c\.npz: not a deftransfer poses archive"):
        npz_poses(tmp_path / "c.npz", mesh)
    (tmp_path / "w.npz").write_bytes(npz_bytes(poses=np.zeros((1, 5, 3)), names=np.array(["a"])))
    with pytest.raises(PoseError, match=r"w\.npz: its poses have shape \(1, 5, 3\)"):
        npz_poses(tmp_path / "w.npz", mesh)

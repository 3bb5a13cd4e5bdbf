import numpy as np
import pytest
from helpers import bend, write_obj_text

from deftransfer.errors import PoseError
from deftransfer.io import PoseSet, npz_bytes, npz_pose_bytes, npz_poses, read_obj
from deftransfer.io.frames import FileFrames, ZipMemberFrames
from deftransfer.io.npz import npz_sink
from deftransfer.io.sinks import written_files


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


def test_the_streamed_archive_is_byte_identical_to_the_whole_one(tmp_path, sphere):
    V, F = sphere
    mesh = read_obj(write_obj_text(tmp_path / "ball.obj", V, F))
    poses = PoseSet(mesh=mesh, V_poses=np.stack([bend(V, a) for a in np.linspace(-1, 1, 7)]),
                    names=tuple("abcdefg"), name="ball", fps=24)
    whole = npz_pose_bytes(poses)  # np.lib.format.write_array + zipfile.writestr
    for chunk in (1, 3, 64):
        assert dict(written_files(npz_sink, poses, chunk)) == {"ball.npz": whole}


@pytest.mark.parametrize("compressed", [False, True])
def test_poses_are_read_lazily_from_a_stored_or_compressed_member(tmp_path, sphere, compressed):
    V, F = sphere
    mesh = read_obj(write_obj_text(tmp_path / "ball.obj", V, F))
    V_poses = np.stack([bend(V, a) for a in np.linspace(-1, 1, 5)])
    save = np.savez_compressed if compressed else np.savez
    save(tmp_path / "p.npz", poses=V_poses, names=np.array(list("abcde")))
    names, back = npz_poses(tmp_path / "p.npz", mesh)
    assert names == list("abcde")
    assert isinstance(back, ZipMemberFrames if compressed else FileFrames)
    np.testing.assert_array_equal(back[3:5], V_poses[3:5])
    np.testing.assert_array_equal(back[1], V_poses[1])  # backwards: the stream starts again
    np.testing.assert_array_equal(back, V_poses)
    V_poses[4, 7, 1] = np.inf
    save(tmp_path / "p.npz", poses=V_poses, names=np.array(list("abcde")))
    with pytest.raises(PoseError, match=r"p\.npz: its poses have shape \(5, 162, 3\) and its "
                       r"names \(5,\); expected \(P, 162, 3\) finite numbers"):
        npz_poses(tmp_path / "p.npz", mesh)

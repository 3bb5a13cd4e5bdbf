import warnings

import numpy as np
import pytest
from helpers import bend, icosphere, random_rotation, rel_error, run_cli, write_obj_text

from deftransfer.errors import ConfigError, DeftransferWarning
from deftransfer.geometry import bbox_diagonal
from deftransfer.io import mesh_from_arrays, read_obj
from deftransfer.poses import pose_scale_estimate, read_poses, scaled_poses
from deftransfer.progress import Progress


def test_pose_scale_estimate_undoes_an_export_scale_of_moved_poses(rng):
    V, F = icosphere(2)
    poses = np.stack([0.1 * V @ random_rotation(rng).T + rng.standard_normal(3)
                      for _ in range(3)])
    assert pose_scale_estimate(V, F, poses) == pytest.approx(10.0, rel=1e-12)
    assert pose_scale_estimate(V, F, np.zeros((2, *V.shape))) == 1.0  # no edge to measure


def test_scaled_poses_by_a_factor_by_the_estimate_or_kept_with_a_warning():
    V, F = icosphere(2)
    reference = mesh_from_arrays(V, F)
    poses = np.stack([bend(V, 0.3), bend(V, 0.6)]) * 0.01
    estimate = pose_scale_estimate(V, F, poses)
    got, used = scaled_poses(poses, reference, "auto", "poses")
    assert used == estimate and np.array_equal(got, poses * estimate)
    got, used = scaled_poses(poses, reference, 2, "poses")
    assert used == 2.0 and np.array_equal(got, poses * 2)
    with pytest.warns(DeftransferWarning, match=r"^poses: the poses are about 0\.0\d+ times the "
                      r"size of the source reference .*pass --pose-scale \d+"):
        got, used = scaled_poses(poses, reference, None, "poses")
    assert used == 1.0 and got is poses
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        scaled_poses(poses * estimate, reference, None, "poses")  # the right size: no warning


def test_read_poses_names_labels_and_refuses_a_name_twice(tmp_path):
    V, F = icosphere(1)
    reference = read_obj(write_obj_text(tmp_path / "ref.obj", V, F))
    (tmp_path / "b").mkdir()
    paths = [write_obj_text(tmp_path / "walk_01.obj", bend(V, 0.2), F),
             write_obj_text(tmp_path / "walk_02.obj", bend(V, 0.4), F)]
    read = read_poses(paths, reference, Progress(True))
    assert read.names == ("walk_01", "walk_02") and read.labels == ("walk_01.obj", "walk_02.obj")
    assert read.V.shape == (2, len(V), 3)
    assert np.allclose(read.V[1], bend(V, 0.4), rtol=0, atol=1e-12)
    again = write_obj_text(tmp_path / "b" / "walk_01.obj", V, F)
    with pytest.raises(ConfigError, match=r"b/walk_01\.obj: has the same name as .*/walk_01\.obj; "
                       "outputs are named after the pose files, so rename one"):
        read_poses([*paths, again], reference, Progress(True))
    assert read_poses([], reference, Progress(True)).V.shape == (0, len(V), 3)


@pytest.mark.parametrize("budget, reads", [(10**9, 0), (1, 3)])
def test_pose_files_are_held_as_checked_within_a_memory_budget(tmp_path, monkeypatch,
                                                                budget, reads):
    """OBJ poses are read once (their check) while they fit HELD_POSE_BYTES; past it each
    is let go as it is read and read again from its file when it is needed."""
    from deftransfer import poses as module
    from deftransfer.io.obj import read as obj_read

    V, F = icosphere(1)
    reference = read_obj(write_obj_text(tmp_path / "ref.obj", V, F))
    paths = [write_obj_text(tmp_path / f"p{k}.obj", bend(V, 0.1 * k), F) for k in range(3)]
    monkeypatch.setattr(module, "HELD_POSE_BYTES", budget)
    read = read_poses(paths, reference, Progress(True))
    counted = []
    original = obj_read.read_obj_pose
    monkeypatch.setattr(obj_read, "read_obj_pose",
                        lambda *a: counted.append(a[0]) or original(*a))
    np.testing.assert_array_equal(np.asarray(read.V),
                                  np.stack([read_obj(p).V for p in paths]))
    assert len(counted) == reads


def test_a_long_clip_s_scale_is_measured_on_an_even_sample_of_its_lazy_frames():
    from deftransfer.io.frames import ArrayFrames
    from deftransfer.poses import POSE_SCALE_SAMPLE, pose_scale_sample

    V, F = icosphere(1)
    poses = np.stack([bend(V, a) for a in np.linspace(-1, 1, 3 * POSE_SCALE_SAMPLE)]) * 0.5
    poses[1] *= 100  # a frame off the sample changes nothing
    sample = pose_scale_sample(len(poses))
    assert len(sample) == POSE_SCALE_SAMPLE and 1 not in sample
    assert sample[0] == 0 and sample[-1] == len(poses) - 1
    assert pose_scale_estimate(V, F, ArrayFrames(poses)) == pose_scale_estimate(
        V, F, poses[sample])
    short = poses[2:12]  # up to the sample's size: every pose, as before
    assert pose_scale_estimate(V, F, ArrayFrames(short)) == pose_scale_estimate(V, F, short)
    got, used = scaled_poses(ArrayFrames(short), mesh_from_arrays(V, F), "auto", "poses")
    assert used == pytest.approx(2.0, rel=0.01) and np.array_equal(got[3:5], short[3:5] * used)


def test_pose_scale_mismatch_warns_and_auto_fixes(inputs, tmp_path, capsys):
    """Poses exported at 1/10 the reference's size: a warning naming --pose-scale, and
    ``--pose-scale auto`` gives results of the right size (a given factor: above)."""
    Vs, Fs = icosphere(2)
    small = [write_obj_text(tmp_path / f"s{i}.obj", bend(Vs, 0.4 * i) / 10, Fs) for i in (1, 2)]
    corr = inputs / "corr" / "correspondence.npz"
    base = ["transfer", "--correspondence", corr, "--no-html", "-q"]

    code, _, err = run_cli([*base, "--poses", inputs / "p1.obj", inputs / "p2.obj", "--out",
                            tmp_path / "ref"], capsys)
    assert code == 0 and err == ""
    ref = [read_obj(tmp_path / "ref" / f"p{i}.obj").V for i in (1, 2)]
    diag = bbox_diagonal(ref[0])

    code, _, err = run_cli([*base, "--poses", *small, "--out", tmp_path / "warned"], capsys)
    assert code == 0
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("deftransfer: warning: "), err
    assert "--pose-scale" in lines[0] and "about 0.1 times the size" in lines[0]
    shrunk = read_obj(tmp_path / "warned" / "s1.obj").V
    assert 0.08 < bbox_diagonal(shrunk) / diag < 0.12  # without the fix: a tiny target

    code, _, err = run_cli([*base, "--poses", *small, "--out", tmp_path / "auto",
                            "--pose-scale", "auto"], capsys)
    assert code == 0 and err == ""
    for i in (1, 2):
        fixed = read_obj(tmp_path / "auto" / f"s{i}.obj").V
        assert abs(bbox_diagonal(fixed) / bbox_diagonal(ref[i - 1]) - 1) < 0.05
        assert rel_error(fixed, ref[i - 1]) < 0.05

import numpy as np
import pytest

from deftransfer.io.frames import ArrayFrames, FileFrames, FileSequenceFrames, StackedFrames


def test_frames_index_like_the_array_they_stand_for(tmp_path, rng):
    V = rng.normal(size=(7, 5, 3))
    (tmp_path / "v.bin").write_bytes(b"head" + V.astype(">f8").tobytes())
    on_disk = FileFrames(tmp_path / "v.bin", offset=4, count=7, n=5, dtype=">f8")
    one_each = FileSequenceFrames([f"{k}" for k in range(2)], 5, lambda p: V[int(p)])
    rest = FileFrames(tmp_path / "v.bin", offset=4 + 4 * 120, count=3, n=5, dtype=">f8")
    stacked = StackedFrames([one_each, ArrayFrames(V[2:4]), rest])
    for frames in (on_disk, stacked, ArrayFrames(V)):
        assert frames.shape == V.shape and len(frames) == 7
        np.testing.assert_array_equal(frames[2:6], V[2:6])
        np.testing.assert_array_equal(frames[1:7:2], V[1:7:2])
        np.testing.assert_array_equal(frames[-1], V[-1])
        np.testing.assert_array_equal(frames[[5, 0]], V[[5, 0]])
        np.testing.assert_array_equal(np.asarray(frames), V)
        np.testing.assert_array_equal(frames.scaled(2.5)[3:], V[3:] * 2.5)
        assert [start for start, _ in frames.blocks(3)] == [0, 3, 6]
        with pytest.raises(IndexError):
            frames[7]
    assert not StackedFrames([ArrayFrames(np.r_[V[:1], V[:1] * np.nan])]).all_finite()


def test_a_file_cut_during_the_transfer_is_a_pose_error(tmp_path):
    from deftransfer.errors import PoseError

    (tmp_path / "v.bin").write_bytes(np.zeros((4, 2, 3), "<f4").tobytes())
    frames = FileFrames(tmp_path / "v.bin", offset=0, count=4, n=2, dtype="<f4")
    (tmp_path / "v.bin").write_bytes(bytes(40))
    with pytest.raises(PoseError, match=r"v\.bin: cannot be read any more \(it ends early\); "
                       "it changed while the poses were transferred"):
        frames[2:4]


def test_held_file_frames_come_from_memory_until_released(rng):
    V = rng.normal(size=(2, 5, 3))
    read = []
    frames = FileSequenceFrames(["a", "b"], 5, lambda p: read.append(p) or np.zeros((5, 3)),
                                held=V)
    np.testing.assert_array_equal(frames[0:2], V)
    assert frames.held_bytes == V.nbytes and not read
    frames.release()
    assert frames.held_bytes == 0
    np.testing.assert_array_equal(frames[1], np.zeros((5, 3)))  # from its file now
    assert read == ["b"]

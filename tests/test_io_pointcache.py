import struct

import numpy as np
import pytest
from helpers import bend, write_obj_text

from deftransfer.errors import PoseError
from deftransfer.io import PoseSet, mdd_bytes, mdd_poses, pc2_bytes, pc2_poses, read_obj
from deftransfer.io.frames import FileFrames
from deftransfer.io.pointcache import mdd_sink, pc2_sink
from deftransfer.io.sinks import written_files


@pytest.fixture
def poses(tmp_path, sphere):
    V, F = sphere
    mesh = read_obj(write_obj_text(tmp_path / "ball.obj", V, F))
    return PoseSet(mesh=mesh, V_poses=np.stack([bend(V, a) for a in (0.2, 0.6, 1.2, -0.4)]),
                   names=("a", "b", "c", "d"), fps=25)


@pytest.mark.parametrize(("write", "read", "suffix"), [(pc2_bytes, pc2_poses, "pc2"),
                                                        (mdd_bytes, mdd_poses, "mdd")])
def test_round_trip_in_frame_order(tmp_path, poses, write, read, suffix):
    path = tmp_path / f"walk.{suffix}"
    path.write_bytes(write(poses))
    names, V = read(path, poses.mesh)
    assert names == ["walk-0001", "walk-0002", "walk-0003", "walk-0004"]
    np.testing.assert_allclose(V, poses.V_poses, rtol=0, atol=4e-7)


def test_pc2_header_starts_at_frame_one(poses):
    data = pc2_bytes(poses)
    magic, version, n, start, rate, samples = struct.unpack_from("<12siiffi", data)
    assert (magic, version, n, start, rate, samples) == (b"POINTCACHE2\0", 1, 162, 1.0, 1.0, 4)
    assert len(data) == 32 + 4 * 162 * 12


def test_mdd_times_follow_the_frame_rate(poses):
    data = mdd_bytes(poses)
    assert struct.unpack_from(">ii", data) == (4, 162)
    np.testing.assert_allclose(np.frombuffer(data, ">f4", 4, 8), np.arange(4) / 25, rtol=1e-7)


@pytest.mark.parametrize(("write", "read", "suffix"), [(pc2_bytes, pc2_poses, "pc2"),
                                                        (mdd_bytes, mdd_poses, "mdd")])
def test_bad_point_caches(tmp_path, poses, sphere, write, read, suffix):
    V, _ = sphere
    data = write(poses)
    (tmp_path / f"cut.{suffix}").write_bytes(data[:-12])
    with pytest.raises(PoseError, match=rf"cut\.{suffix}: .* bytes, but its header says 4 "
                       r"frames of 162 vertices; the file is truncated"):
        read(tmp_path / f"cut.{suffix}", poses.mesh)
    tetrahedron = [[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]]
    other = read_obj(write_obj_text(tmp_path / "small.obj", V[:4], np.array(tetrahedron)))
    (tmp_path / f"ok.{suffix}").write_bytes(data)
    with pytest.raises(PoseError, match=rf"ok\.{suffix}: has 162 vertices, the source "
                       r"reference \(small\.obj\) has 4"):
        read(tmp_path / f"ok.{suffix}", other)


def test_pc2_needs_its_header(tmp_path, poses):
    (tmp_path / "x.pc2").write_bytes(b"\0" * 64)
    with pytest.raises(PoseError, match=r"x\.pc2: not a PC2 point cache"):
        pc2_poses(tmp_path / "x.pc2", poses.mesh)


@pytest.mark.parametrize(("write", "read"), [(pc2_bytes, pc2_poses), (mdd_bytes, mdd_poses)])
def test_damaged_caches_raise_pose_errors_only(tmp_path, poses, write, read):
    """Bytes flipped, cut or appended anywhere: the poses, or a PoseError, nothing else."""
    rng = np.random.default_rng(3)
    data = bytearray(write(poses))
    outcomes = set()
    for trial in range(200):
        bad = bytearray(data)
        kind = trial % 3
        if kind == 0:
            at = rng.integers(0, 64, size=4)  # mostly the header
            bad[at[0]] = int(rng.integers(0, 256))
        elif kind == 1:
            bad = bad[: int(rng.integers(0, len(bad)))]
        else:
            bad += bytes(rng.integers(0, 256, size=int(rng.integers(1, 40)), dtype=np.uint8))
        path = tmp_path / f"bad.{read.__name__[:3]}"
        path.write_bytes(bytes(bad))
        try:
            names, V = read(path, poses.mesh)
        except PoseError:
            outcomes.add("refused")
            continue
        outcomes.add("read")
        assert V.shape == (len(names), 162, 3) and np.isfinite(V).all()
    assert outcomes == {"refused", "read"}  # both kinds of damage were met


@pytest.mark.parametrize(("sink", "dtype", "suffix"), [(pc2_sink, "<f4", "pc2"),
                                                       (mdd_sink, ">f4", "mdd")])
def test_streamed_caches_are_the_header_then_every_frame_whatever_the_chunk(
        poses, sink, dtype, suffix):
    P, n = poses.V_poses.shape[:2]
    head = (struct.pack("<12siiffi", b"POINTCACHE2\0", 1, n, 1.0, 1.0, P) if suffix == "pc2"
            else struct.pack(">ii", P, n) + (np.arange(P) / 25).astype(">f4").tobytes())
    expected = head + poses.V_poses.astype(dtype).tobytes()  # the format, written out
    for chunk in (1, 3, 64):
        assert dict(written_files(sink, poses, chunk)) == {f"poses.{suffix}": expected}


def test_point_caches_are_read_lazily_and_checked_in_one_pass(tmp_path, poses, monkeypatch):
    path = tmp_path / "walk.pc2"
    path.write_bytes(pc2_bytes(poses))
    monkeypatch.setenv("DEFTRANSFER_MAX_INPUT_MB", "0.001")  # no limit: read a frame at a time
    _, V = pc2_poses(path, poses.mesh)
    assert isinstance(V, FileFrames) and V.shape == (4, 162, 3)
    np.testing.assert_array_equal(V[1:3], poses.V_poses[1:3].astype("<f4"))
    np.testing.assert_array_equal(V[[3, 0]], poses.V_poses[[3, 0]].astype("<f4"))
    bad = bytearray(path.read_bytes())
    bad[-4:] = np.array([np.nan], "<f4").tobytes()  # the last coordinate of the last frame
    path.write_bytes(bytes(bad))
    with pytest.raises(PoseError, match=r"walk\.pc2: has coordinates that are not finite"):
        pc2_poses(path, poses.mesh)

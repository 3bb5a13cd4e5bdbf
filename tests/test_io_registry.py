import numpy as np
import pytest
from helpers import write_obj_text

from deftransfer.errors import ConfigError
from deftransfer.io import PoseSet, output_format, pose_format, read_obj


def test_unknown_output_format_lists_the_known_ones():
    with pytest.raises(ConfigError, match=r"unknown output format 'abc'; choose from obj") as e:
        output_format("abc")
    assert e.value.parameter == "formats"
    with pytest.raises(ConfigError, match=r"reads, but does not write, the format 'fbx'"):
        output_format("fbx")


def test_pose_files_are_read_by_suffix_obj_otherwise(tmp_path, sphere):
    V, F = sphere
    ref = read_obj(write_obj_text(tmp_path / "ref.obj", V, F))
    assert pose_format("a/b.OBJ").name == "obj"
    assert pose_format("a/b.mesh").name == "obj"
    names, poses = pose_format("p.obj").read(write_obj_text(tmp_path / "p.obj", 2 * V, F), ref)
    assert names == ["p"] and poses.shape == (1, len(V), 3)
    np.testing.assert_allclose(poses[0], 2 * V)


def test_obj_writer_names_files_after_the_poses(tmp_path, sphere):
    V, F = sphere
    ref = read_obj(write_obj_text(tmp_path / "ref.obj", V, F))
    files = dict(output_format("obj").write(PoseSet(
        mesh=ref, V_poses=np.stack([V, 2 * V]), names=("a", "b"), comments=("one", "two"))))
    assert list(files) == ["a.obj", "b.obj"]
    assert files["b.obj"].startswith(b"# two\n")


def test_every_format_streams_and_a_whole_file_writer_is_streamed_too(tmp_path, sphere):
    from deftransfer.io import FORMATS, Format, opener
    from deftransfer.io.sinks import written_files

    V, F = sphere
    mesh = read_obj(write_obj_text(tmp_path / "ball.obj", V, F))
    poses = PoseSet(mesh=mesh, V_poses=np.stack([V, V * 2, V * 3]), names=("a", "b", "c"))
    assert all(fmt.open is not None for fmt in FORMATS.values() if fmt.write is not None)
    only_write = Format(name="pc2-like", suffix=".x", description="", write=FORMATS["pc2"].write)
    assert opener(only_write) is not FORMATS["pc2"].open
    assert dict(written_files(opener(only_write), poses, 2)) == dict(FORMATS["pc2"].write(poses))
    with pytest.raises(ConfigError, match="format reader-only writes no results"):
        opener(Format(name="reader-only", suffix=".y", description=""))


def test_a_format_whose_extra_is_missing_is_refused_with_the_fix(monkeypatch):
    from deftransfer.io import FORMATS, Format

    monkeypatch.setitem(FORMATS, "needy", Format(
        name="needy", suffix=".needy", description="", write=FORMATS["pc2"].write,
        requires=("deftransfer_no_such_module", "needy")))
    with pytest.raises(ConfigError, match=r"^format needy needs the extra needy, which is not "
                       r"installed: pip install 'deftransfer\[needy\]'"):
        output_format("needy")

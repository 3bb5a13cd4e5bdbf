import pytest
from helpers import icosphere

from deftransfer.output import Staging


def test_staging_is_all_or_nothing(tmp_path):
    (tmp_path / "old.obj").write_text("# deftransfer: earlier result")
    with pytest.raises(RuntimeError), Staging() as stage:
        stage.add(tmp_path / "old.obj", b"new")
        stage.add(tmp_path / "other.obj", b"new")
        raise RuntimeError("boom")
    assert (tmp_path / "old.obj").read_text() == "# deftransfer: earlier result"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.obj"]


def test_library_error_names_the_parameter_not_a_flag(tmp_path):
    from deftransfer.errors import OutputError

    (tmp_path / "results").write_text("a file")
    with pytest.raises(OutputError, match=r"results: is a file, not a folder; choose another "
                       r"output folder$") as caught, Staging() as stage:
        stage.add(tmp_path / "results" / "a.obj", b"x")
    assert caught.value.parameter == "out_dir"


def test_umask_is_never_changed(tmp_path, monkeypatch):
    """The kernel applies the umask to the temporary file: no process-wide umask flip."""
    import os

    def forbidden(mask):
        raise AssertionError("os.umask called")

    monkeypatch.setattr(os, "umask", forbidden)
    with Staging() as stage:
        stage.add(tmp_path / "a.txt", b"hello")
        stage.commit()
    assert (tmp_path / "a.txt").read_bytes() == b"hello"


def test_a_result_obj_is_replaced_only_for_its_own_target(tmp_path):
    from deftransfer.io import result_header
    from deftransfer.output.replace_rules import result_for

    target, other = tmp_path / "lion.obj", tmp_path / "cat.obj"
    header = result_header(target=target, pose="walk_01", correspondence="c.npz", version="1")
    result = tmp_path / "walk_01.obj"
    result.write_text("".join(f"# {line}\n" for line in header.splitlines()) + "v 0 0 0\n")
    users = tmp_path / "notes.obj"
    users.write_text("# deftransfer is mentioned, but this is no result\nv 0 0 0\n")
    assert result_for(target)(result) and result_for(None)(result)
    assert not result_for(other)(result)
    assert not result_for(target)(users) and not result_for(None)(users)


def test_one_file_formats_are_replaced_when_their_reader_reads_them_for_the_target(
        tmp_path, sphere):
    from deftransfer.io import PoseSet, mesh_from_arrays, output_format
    from deftransfer.output.replace_rules import format_result_for

    V, F = sphere
    target = mesh_from_arrays(V, F)

    def obj_rule(path):
        return True

    assert format_result_for(output_format("obj"), target, obj_rule) is obj_rule
    rule = format_result_for(output_format("npz"), target, obj_rule)
    (data,) = [d for _, d in output_format("npz").write(PoseSet(
        mesh=target, V_poses=V[None], names=("p",), name="poses"))]
    (tmp_path / "poses.npz").write_bytes(data)
    (tmp_path / "users.npz").write_bytes(b"deftransfer, but not an archive")
    assert rule(tmp_path / "poses.npz") and not rule(tmp_path / "users.npz")
    smaller = mesh_from_arrays(*icosphere(1))  # poses of another target
    assert not format_result_for(output_format("npz"), smaller, obj_rule)(tmp_path / "poses.npz")


def test_refuse_early_raises_before_anything_is_staged(tmp_path):
    from deftransfer.errors import OutputError
    from deftransfer.output.commit import refuse_early

    (tmp_path / "mine.obj").write_text("the user's")
    with Staging() as stage:
        refuse_early(stage, [(tmp_path / "new.obj", None)])
        with pytest.raises(OutputError, match=r"mine\.obj: exists and is not a result of "
                           "deftransfer for this target"):
            refuse_early(stage, [(tmp_path / "new.obj", None), (tmp_path / "mine.obj", None)])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine.obj"]


def test_a_file_written_in_parts_is_staged_and_must_be_finished(tmp_path):
    with Staging() as stage:
        fh = stage.open(tmp_path / "big.bin")
        fh.write(b"first ")
        assert not (tmp_path / "big.bin").exists() and fh.name.startswith(str(tmp_path))
        with pytest.raises(RuntimeError, match="big.bin"):
            stage.commit()  # still being written
        fh.write(b"second deftransfer")
        fh.close()
        assert stage.commit() == [tmp_path / "big.bin"]
    assert (tmp_path / "big.bin").read_bytes() == b"first second deftransfer"
    with pytest.raises(ValueError, match="stop"), Staging() as stage:
        stage.open(tmp_path / "big.bin").write(b"half")
        raise ValueError("stop")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.bin"]  # as it was
    assert (tmp_path / "big.bin").read_bytes() == b"first second deftransfer"

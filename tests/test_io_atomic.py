import pytest

from deftransfer.io import Staging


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

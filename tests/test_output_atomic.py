import os
import shutil
import time
from pathlib import Path

import pytest
from helpers import assert_one_line_error, run_cli, snapshot

from deftransfer.commands import run_transfer
from deftransfer.errors import OutputError
from deftransfer.output import atomic, write_bytes_atomic, write_text_atomic
from deftransfer.output.atomic import STAGING_PREFIX, remove_stale_temporaries
from deftransfer.output.commit import Staging
from deftransfer.settings import OutputOptions


def test_atomic_writes_replace_a_file_whole_and_leave_no_temporary(tmp_path):
    path = tmp_path / "sub" / "page.html"
    write_text_atomic(path, "old")
    real = os.replace

    def fail(a, b):
        raise OSError(28, "No space left on device")

    os.replace = fail
    try:
        with pytest.raises(OutputError, match=r"page\.html: cannot write \(No space left"):
            write_bytes_atomic(path, b"new")
    finally:
        os.replace = real
    assert path.read_text() == "old"
    write_bytes_atomic(path, b"new")
    assert path.read_bytes() == b"new" and os.listdir(path.parent) == ["page.html"]


def test_an_atomic_write_into_a_file_names_it(tmp_path):
    (tmp_path / "results").write_text("a file")
    with pytest.raises(OutputError, match=r"results: is a file, not a folder"):
        write_bytes_atomic(tmp_path / "results" / "a.obj", b"x")


def test_stale_temporaries_are_removed_and_live_ones_kept(tmp_path):
    import fcntl

    dead = tmp_path / f"{STAGING_PREFIX}dead"
    dead.mkdir()
    (dead / ".lock").write_text("")
    (dead / "1-p1.obj").write_bytes(b"x" * 1000)
    live = tmp_path / f"{STAGING_PREFIX}live"
    live.mkdir()
    fd = os.open(live / ".lock", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)  # a running process owns it
    legacy = tmp_path / ".p1-1a2b3c4d.obj.part"  # the temporary files of earlier versions
    legacy.write_bytes(b"half")
    young = tmp_path / ".p2-5e6f7a8b.obj.part"
    young.write_bytes(b"half")
    old = time.time() - 3600
    os.utime(legacy, (old, old))
    user = tmp_path / ".notes.part"
    user.write_text("the user's")
    try:
        assert remove_stale_temporaries(tmp_path) == 2
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
            [live.name, young.name, user.name])
    finally:
        os.close(fd)
    assert remove_stale_temporaries(tmp_path) == 1  # its owner is gone now
    assert not live.exists()


def commands(inputs: Path) -> dict[str, list]:
    return {
        "correspond": ["correspond", inputs / "src.obj", inputs / "tgt.obj", inputs / "m.yml"],
        "transfer": ["transfer", "--poses", inputs / "p1.obj", "--correspondence",
                     inputs / "corr" / "correspondence.npz"],
        "run": ["run", inputs / "job.yml"],
    }


@pytest.mark.parametrize(("command", "where"), [("correspond", "is-a-file"),
                                                ("transfer", "under-a-file"),
                                                ("run", "is-a-file"), ("run", "under-a-file")])
def test_output_folder_cannot_be_created(inputs, tmp_path, capsys, command, where):
    blocker = tmp_path / "results"
    blocker.write_text("a regular file, not a folder\n")
    out = blocker if where == "is-a-file" else blocker / "sub" / "dir"
    match = (r"results: is a file, not a folder; choose another output folder with --out"
             if where == "is-a-file" else
             r"results/sub/dir: cannot be created: .*results is a file, not a folder; choose "
             r"another output folder with --out")
    code, stdout, err = run_cli([*commands(inputs)[command], "--out", out, "-q"], capsys)
    assert_one_line_error(code, stdout, err, match)
    assert blocker.read_text() == "a regular file, not a folder\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]  # no stray temp files


def test_read_only_output_folder(inputs, earlier, tmp_path, capsys):
    kept = tmp_path / "kept"
    kept.mkdir()
    kept.chmod(0o555)
    writable = os.access(kept, os.W_OK)
    kept.chmod(0o755)
    if writable:  # before copying the earlier results in
        pytest.skip("running as root: a read-only folder is still writable")
    shutil.copytree(earlier, kept, dirs_exist_ok=True)
    before = snapshot(kept)
    kept.chmod(0o555)
    try:
        code, stdout, err = run_cli([*commands(inputs)["transfer"], "--out", kept, "-q"], capsys)
        assert_one_line_error(code, stdout, err, r"kept: cannot write to this folder \("
                              r"Permission denied\); choose another one with --out")
    finally:
        kept.chmod(0o755)
    assert snapshot(kept) == before


def test_results_are_readable_by_others(inputs, tmp_path):
    """Results get the usual permissions (0o666 less the umask), not mkstemp's 0o600."""
    mask = os.umask(0o022)
    os.umask(mask)
    out = tmp_path / "o"
    run_transfer([inputs / "p1.obj"], out_dir=out,
                 correspondence=inputs / "corr" / "correspondence.npz",
                 output=OutputOptions(html=False))
    assert (out / "p1.obj").stat().st_mode & 0o777 == 0o666 & ~mask


def test_a_staging_folder_that_cannot_be_renamed_while_locked(tmp_path, monkeypatch):
    real, refused = os.rename, []

    def windows_rename(a, b):
        if Path(a).name.startswith(".deftransfer-new-") and not refused:
            refused.append(a)  # the first time: its lock file is open
            raise PermissionError(13, "Access is denied")
        return real(a, b)

    monkeypatch.setattr(os, "rename", windows_rename)
    with Staging() as stage:
        stage.add(tmp_path / "a.obj", b"# deftransfer a")
        (staging,) = atomic.staging_folders(tmp_path)
        with atomic.taken_over(staging) as dead:
            assert not dead  # locked again after the rename
        stage.commit()
    assert refused and (tmp_path / "a.obj").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.obj"]

"""The file-system seam (deftransfer.output.filesystem): a write that fails is one line,
and the output folder is left exactly as it was; what Windows refuses is coped with.

The faults are made real two ways: a small tmpfs really fills up (mounted by the test,
when it runs as root and may mount), and the library's file-system seam
(:data:`deftransfer.output.filesystem.FILES`, see tests/faults.py) fails the n-th open, write,
fsync, close, mkdir, link, replace or rename of a run, for every n, in every command and
every format's sink: ENOSPC, EDQUOT, EIO, EROFS and EACCES in turn. After each: exit
status 2, one line ``deftransfer: error: <file>: cannot write (<cause>); <fix>``, the
folder byte for byte as before, no staging folder left, and nothing left to finish (the
demo's, a batch task's and the add-on engines' write errors are in their own files, with
the same faults). A destination another program holds open is tried again, then named;
where folders cannot be opened (Windows), they are not synced.
"""

from __future__ import annotations

import contextlib
import errno
import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from faults import (
    ERRNOS,
    OPERATIONS,
    Counting,
    Failing,
    assert_write_error,
    folder_state,
    seam,
)
from helpers import bend, icosphere, run_cli, write_obj_text

from deftransfer.commands import run_correspond, run_transfer
from deftransfer.errors import OutputError
from deftransfer.output import atomic, filesystem
from deftransfer.output.commit import Staging, finish_interrupted_commits
from deftransfer.settings import OutputOptions


@pytest.fixture(scope="module")
def earlier(inputs, tmp_path_factory) -> Path:
    """A folder of a complete earlier run (correspondence, results, pages) that every
    case writes a copy of."""
    out = tmp_path_factory.mktemp("earlier")
    run_correspond(inputs / "src.obj", inputs / "tgt.obj", inputs / "m.yml", out_dir=out)
    run_transfer([inputs / "p1.obj", inputs / "p2.obj"], out_dir=out,
                 output=OutputOptions(formats=("obj", "glb", "pc2", "mdd", "npz")))
    shutil.copy(inputs / "p2.obj", inputs.parent / "q2.obj")  # a new pose name
    return out


def cases(inputs: Path) -> dict[str, list]:
    """Every command that writes an output folder (``OUT``: where it writes), with a
    pose replacing an earlier result (p1) and a new one (q2)."""
    poses = [inputs / "p1.obj", inputs.parent / "q2.obj"]
    return {
        "transfer": ["transfer", "--poses", *poses, "--correspondence",
                     inputs / "corr" / "correspondence.npz", "--out", "OUT"],
        # (the pages' every call fails in "transfer": these are for the formats' sinks)
        "transfer-formats": ["transfer", "--poses", *poses, "--format", "glb,pc2,mdd,npz",
                             "--correspondence", inputs / "corr" / "correspondence.npz",
                             "--out", "OUT", "--no-html"],
        "transfer-usd": ["transfer", "--poses", *poses, "--format", "usd,usda,usdz",
                         "--correspondence", inputs / "corr" / "correspondence.npz",
                         "--out", "OUT", "--no-html"],
        "correspond": ["correspond", inputs / "src.obj", inputs / "tgt.obj", inputs / "m.yml",
                       "--out", "OUT"],
        "run": ["run", inputs / "job.yml", "--out", "OUT", "--format", "obj,npz", "--no-html"],
        "markers": ["markers", inputs / "src.obj", inputs / "tgt.obj", "--out", "OUT"],
        "blender": ["blender", "--out", "OUT"],
    }


def argv_into(argv: list, out: Path) -> list:
    return [out if a == "OUT" else a for a in argv] + ["-q"] * (argv[0] != "blender")


def fault_cases(capsys, monkeypatch, argv: list, earlier: Path, work: Path) -> int:
    """Run ``argv`` into a copy of ``earlier`` once counting the seam's calls, then once
    per call with that call failing; returns the number of failing runs."""
    out = work / "out"
    shutil.copytree(earlier, out)
    with seam(monkeypatch, Counting()) as counting:
        code, _, err = run_cli(argv_into(argv, out), capsys)
    assert code == 0, err
    calls = counting.calls
    shutil.rmtree(out)
    before = folder_state(earlier)  # what each copy holds before its run
    runs = 0
    for operation in OPERATIONS:
        for n in range(1, calls[operation] + 1):
            # (a hard link refused, EACCES or EPERM, is a file system without them: the
            # commit goes on without copies of what it replaces, see the test below)
            causes = ERRNOS if operation != "link" else ERRNOS[:-1]
            cause = causes[runs % len(causes)]
            shutil.copytree(earlier, out)
            with seam(monkeypatch, Failing(operation, n, cause)) as failing:
                result = run_cli(argv_into(argv, out), capsys)
            assert failing.failed, (operation, n)
            with pytest.MonkeyPatch.context():
                try:
                    assert_write_error(*result, cause, out)
                except AssertionError as err:
                    raise AssertionError(f"{argv[0]}: {operation} #{n}: {err}") from None
            assert folder_state(out) == before, (operation, n, argv[0])
            assert atomic.staging_folders(out) == [] and finish_interrupted_commits(out) == []
            shutil.rmtree(out)
            runs += 1
    return runs


@pytest.mark.parametrize("case", [
    "transfer", "transfer-formats",
    pytest.param("transfer-usd", marks=pytest.mark.skipif(
        importlib.util.find_spec("pxr") is None, reason="the usd extra (usd-core) is not "
        "installed: its sinks are not tried")),
    "correspond", "run", "markers", "blender"])
def test_every_failing_call_of_a_command_is_one_line_and_changes_nothing(
        case, inputs, earlier, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(filesystem, "REPLACE_PATIENCE", 0.0)  # EACCES: no held file to wait for
    runs = fault_cases(capsys, monkeypatch, cases(inputs)[case], earlier, tmp_path)
    assert runs >= 10, runs


def test_without_hard_links_a_commit_goes_on_and_a_failed_rename_is_finished_later(
        inputs, earlier, tmp_path, capsys, monkeypatch):
    """No copies of the files a commit replaces: it cannot be undone, so a rename that
    fails after the first leaves its record, and the next command finishes it."""

    class NoLinks(Failing):
        def link(self, *args, **kwargs):
            raise PermissionError(errno.EPERM, os.strerror(errno.EPERM))

    out = tmp_path / "out"
    shutil.copytree(earlier, out)
    argv = argv_into(cases(inputs)["transfer"], out)
    with seam(monkeypatch, NoLinks("replace", 3, errno.EIO)):
        assert_write_error(*run_cli(argv, capsys), errno.EIO, out)
    assert len(finish_interrupted_commits(out)) > 1 and atomic.staging_folders(out) == []
    reference = tmp_path / "reference"
    shutil.copytree(earlier, reference)
    assert run_cli(argv_into(cases(inputs)["transfer"], reference), capsys)[0] == 0
    assert folder_state(out) == folder_state(reference)


def test_a_failing_write_into_a_new_folder_leaves_no_folder(inputs, tmp_path, capsys,
                                                           monkeypatch):
    out = tmp_path / "new" / "sub"
    argv = argv_into(cases(inputs)["transfer"], out)
    with seam(monkeypatch, Failing("write", 3, errno.ENOSPC)):
        assert_write_error(*run_cli(argv, capsys), errno.ENOSPC, out)
    assert not (tmp_path / "new").exists()


# --------------------------------------------------------------------------------------
# A real full disk


def mounted_tmpfs(folder: Path, size: str) -> bool:
    """Mount a tmpfs of ``size`` on ``folder``; False where this process may not."""
    if not sys.platform.startswith("linux") or os.geteuid() != 0 or not shutil.which("mount"):
        return False
    folder.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                          capture_output=True)
    return done.returncode == 0


@pytest.fixture
def small_disk(tmp_path):
    """A 12 MiB file system (a tmpfs), unmounted after the test."""
    disk = tmp_path / "disk"
    if not mounted_tmpfs(disk, "12m"):
        pytest.skip("mounting a tmpfs needs Linux, root and the right to mount")
    yield disk
    subprocess.run(["umount", "-l", str(disk)], check=False)


def fill(disk: Path, leave: int) -> Path:
    """Fill ``disk`` with one file, all but ``leave`` bytes; returns the file."""
    filler = disk / "filler"
    with contextlib.suppress(OSError), open(filler, "wb") as fh:
        while True:
            fh.write(b"\0" * 65536)
            fh.flush()
    size = filler.stat().st_size
    os.truncate(filler, max(size - leave, 0))
    return filler


def test_a_full_disk_is_one_line_and_changes_nothing(inputs, earlier, small_disk, tmp_path,
                                                     capsys):
    """300 poses into a disk with 3 MiB free, into a new folder of it, and one pose onto
    a disk with 16 KiB free; then, with room again, the same run goes through."""
    Vs, Fs = icosphere(2)
    V = np.stack([bend(Vs, 0.001 * k) for k in range(300)])
    clip = tmp_path / "clip.npz"
    np.savez(clip, poses=V, names=np.array([f"f{k:03d}" for k in range(300)]))
    corr = inputs / "corr" / "correspondence.npz"
    out = small_disk / "out"
    shutil.copytree(earlier, out)
    before = folder_state(out)
    filler = fill(small_disk, 3 << 20)
    for folder in (out, small_disk / "new" / "sub"):
        code, stdout, err = run_cli(["transfer", "--poses", clip, "--correspondence", corr,
                                     "--out", folder, "-q"], capsys)
        assert_write_error(code, stdout, err, errno.ENOSPC, folder)
    assert folder_state(out) == before and not (small_disk / "new").exists()
    filler.unlink()
    filler = fill(small_disk, 16 << 10)
    one = tmp_path / "one.obj"
    write_obj_text(one, bend(Vs, 0.3), Fs)
    argv = ["transfer", "--poses", one, "--correspondence", corr, "--out", out, "-q"]
    assert_write_error(*run_cli(argv, capsys), errno.ENOSPC, out)
    assert folder_state(out) == before and atomic.staging_folders(out) == []
    filler.unlink()  # room again
    code, _, err = run_cli(argv, capsys)
    assert code == 0, err
    assert (out / "one.obj").is_file() and (out / "one.html").is_file()


# --------------------------------------------------------------------------------------
# What Windows refuses: replacing an open file, opening a folder


def test_a_destination_held_open_is_tried_again_then_named(tmp_path, monkeypatch):
    real, calls = os.replace, []

    def busy_twice(a, b):
        calls.append(b)
        if len(calls) <= 2:
            raise PermissionError(13, "Permission denied")
        return real(a, b)

    monkeypatch.setattr(os, "replace", busy_twice)
    with Staging() as stage:
        stage.add(tmp_path / "a.obj", b"# deftransfer a")
        stage.commit()
    assert (tmp_path / "a.obj").read_bytes() == b"# deftransfer a" and len(calls) == 3

    monkeypatch.setattr(filesystem, "REPLACE_PATIENCE", 0.2)
    monkeypatch.setattr(os, "replace", lambda a, b: (_ for _ in ()).throw(
        PermissionError(13, "Permission denied")))
    with pytest.raises(OutputError) as caught, Staging() as stage:
        stage.add(tmp_path / "b.obj", b"# deftransfer b")
        stage.add(tmp_path / "index.html", None, last=lambda: b"deftransfer index")
        stage.commit()
    message = str(caught.value)
    assert message == (f"{tmp_path / 'b.obj'}: cannot be replaced (Permission denied); if "
                       "another program has it open (a viewer, an editor, a file sync), close "
                       "it and run the command again, else check the folder's permissions")
    # the commit is undone: the folder is as it was, and nothing is left to finish
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.obj"]
    assert finish_interrupted_commits(tmp_path) == []
    monkeypatch.setattr(os, "replace", real)  # the program let go of the file: run again
    with Staging() as stage:
        stage.add(tmp_path / "b.obj", b"# deftransfer b")
        stage.add(tmp_path / "index.html", None, last=lambda: b"deftransfer index")
        stage.commit()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.obj", "b.obj", "index.html"]


def test_no_folder_sync_where_folders_cannot_be_opened(tmp_path, monkeypatch):
    opened = []
    real = os.open
    monkeypatch.setattr(os, "open", lambda path, *a, **k: (opened.append(path),
                                                           real(path, *a, **k))[1])
    monkeypatch.setattr(filesystem, "FOLDER_SYNC", False)
    filesystem.sync_folder(tmp_path)
    assert opened == []
    shutil.rmtree(tmp_path, ignore_errors=True)

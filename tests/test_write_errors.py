"""A write that fails is one line, and the output folder is left exactly as it was.

The faults are made real two ways: a small tmpfs really fills up (mounted by the test,
when it runs as root and may mount), and the library's file-system seam
(:data:`deftransfer.output.filesystem.FILES`, see tests/faults.py) fails the n-th open, write,
fsync, close, mkdir, link, replace or rename of a run, for every n, in every command and
every format's sink: ENOSPC, EDQUOT, EIO, EROFS and EACCES in turn. After each: exit
status 2, one line ``deftransfer: error: <file>: cannot write (<cause>); <fix>``, the
folder byte for byte as before, no staging folder left, and nothing left to finish.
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
from faults import CAUSES, OPERATIONS, Counting, Failing
from helpers import bend, icosphere, run_cli, write_manifest, write_obj_text

from deftransfer.commands import run_correspond, run_transfer
from deftransfer.output import atomic, filesystem
from deftransfer.output.commit import finish_interrupted_commits
from deftransfer.settings import OutputOptions

ERRNOS = tuple(CAUSES)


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


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file and folder under ``folder`` (hidden ones included) -> its bytes (None
    for a folder)."""
    if not folder.exists():
        return {}
    return {p.relative_to(folder).as_posix(): p.read_bytes() if p.is_file() else None
            for p in sorted(folder.rglob("*"))}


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


@contextlib.contextmanager
def seam(monkeypatch, files: filesystem.FileSystem):
    monkeypatch.setattr(filesystem, "FILES", files)
    try:
        yield files
    finally:
        monkeypatch.setattr(filesystem, "FILES", filesystem.FileSystem())


def assert_write_error(code: int, stdout: str, stderr: str, cause: int, out: Path) -> None:
    """Exit 2 and one line naming a file of ``out`` (or ``out``), the cause and its fix."""
    assert code == 2, stderr
    assert stdout == "" and stderr.count("\n") == 1 and "Traceback" not in stderr, stderr
    line = stderr.rstrip("\n")
    assert line.startswith(f"deftransfer: error: {out}"), line
    assert f"({os.strerror(cause)})" in line, line
    if "cannot be replaced" not in line:  # (a held file's own message: tried again first)
        fix = CAUSES[cause]
        if "cannot write to this folder" in line:
            fix = fix.replace("another output folder", "another one")
        assert line.endswith(f"; {fix} with --out"), line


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
    runs = 0
    for operation in OPERATIONS:
        for n in range(1, calls[operation] + 1):
            # (a hard link refused, EACCES or EPERM, is a file system without them: the
            # commit goes on without copies of what it replaces, see the test below)
            causes = ERRNOS if operation != "link" else ERRNOS[:-1]
            cause = causes[runs % len(causes)]
            shutil.copytree(earlier, out)
            before = snapshot(out)
            with seam(monkeypatch, Failing(operation, n, cause)) as failing:
                result = run_cli(argv_into(argv, out), capsys)
            assert failing.failed, (operation, n)
            with pytest.MonkeyPatch.context():
                try:
                    assert_write_error(*result, cause, out)
                except AssertionError as err:
                    raise AssertionError(f"{argv[0]}: {operation} #{n}: {err}") from None
            assert snapshot(out) == before, (operation, n, argv[0])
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
    assert snapshot(out) == snapshot(reference)


def test_a_failing_write_into_a_new_folder_leaves_no_folder(inputs, tmp_path, capsys,
                                                           monkeypatch):
    out = tmp_path / "new" / "sub"
    argv = argv_into(cases(inputs)["transfer"], out)
    with seam(monkeypatch, Failing("write", 3, errno.ENOSPC)):
        assert_write_error(*run_cli(argv, capsys), errno.ENOSPC, out)
    assert not (tmp_path / "new").exists()


def test_the_demo_and_the_batch_tasks_too(inputs, tmp_path, capsys, monkeypatch):
    """The demo (a run of its config) and a batch's transfer task, whose error is its
    row's one line, and whose folder (results and record) stays as it was."""
    with seam(monkeypatch, Failing("write", 2, errno.EDQUOT)):
        assert_write_error(*run_cli(["demo", "--out", tmp_path / "demo", "-q"], capsys),
                           errno.EDQUOT, tmp_path / "demo")
    assert not (tmp_path / "demo").exists()

    from deftransfer.batch import Outcome, batch_jobs, correspondence_task, transfer_task
    from deftransfer.io.manifest import read_manifest

    manifest = write_manifest(tmp_path / "in", {"run": 3}, targets=("tall",))
    (corr_job,), (job,) = batch_jobs(read_manifest(manifest), tmp_path / "out")
    done = Outcome(target="tall", clip="correspondence", status="done")
    assert correspondence_task(corr_job).status == "done"
    assert transfer_task(job, done).status == "done"
    before = snapshot(tmp_path / "out")
    with seam(monkeypatch, Counting()) as counting:
        assert transfer_task(job, done).status == "done"
    runs = 0
    for operation in ("write", "fsync", "replace"):
        for n in range(1, counting.calls[operation] + 1):
            cause = ERRNOS[runs % len(ERRNOS)]
            with seam(monkeypatch, Failing(operation, n, cause)):
                outcome = transfer_task(job, done)
            assert outcome.status == "failed", (operation, n)
            assert f"({os.strerror(cause)})" in outcome.error and "\n" not in outcome.error
            assert snapshot(tmp_path / "out") == before, (operation, n)
            runs += 1
    assert runs >= 10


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
    before = snapshot(out)
    filler = fill(small_disk, 3 << 20)
    for folder in (out, small_disk / "new" / "sub"):
        code, stdout, err = run_cli(["transfer", "--poses", clip, "--correspondence", corr,
                                     "--out", folder, "-q"], capsys)
        assert_write_error(code, stdout, err, errno.ENOSPC, folder)
    assert snapshot(out) == before and not (small_disk / "new").exists()
    filler.unlink()
    filler = fill(small_disk, 16 << 10)
    one = tmp_path / "one.obj"
    write_obj_text(one, bend(Vs, 0.3), Fs)
    argv = ["transfer", "--poses", one, "--correspondence", corr, "--out", out, "-q"]
    assert_write_error(*run_cli(argv, capsys), errno.ENOSPC, out)
    assert snapshot(out) == before and atomic.staging_folders(out) == []
    filler.unlink()  # room again
    code, _, err = run_cli(argv, capsys)
    assert code == 0, err
    assert (out / "one.obj").is_file() and (out / "one.html").is_file()


def test_the_blender_add_ons_engines_raise_one_line(inputs, tmp_path, monkeypatch):
    """Both engines of the add-on (the library in process; the executable, whose input
    files the engine writes first): the error the add-on reports is one line."""
    from helpers import MARKERS

    from deftransfer.blender.engine import ExecutableEngine, LibraryEngine, Messages
    from deftransfer.errors import OutputError
    from deftransfer.io import read_obj

    source, target = read_obj(inputs / "src.obj"), read_obj(inputs / "tgt.obj")
    markers = np.array([[i, i] for i in MARKERS])
    for engine in (LibraryEngine(), ExecutableEngine(sys.executable)):
        folder = tmp_path / type(engine).__name__
        with seam(monkeypatch, Failing("write", 1, errno.ENOSPC)), pytest.raises(
                OutputError, match=r"cannot write \(No space left on device\); free some "
                "space") as caught:
            engine.correspond(source, target, markers, folder, Messages())
        assert "\n" not in str(caught.value)
        assert not folder.exists() or not any(folder.rglob("*"))

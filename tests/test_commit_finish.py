"""Commits that finish: a run killed during the renames of its commit is completed by the
next command on the folder (``view`` included), so the folder holds every result, page
and index of that run, never a mix of two runs.

The committing process kills itself (SIGKILL) right after its k-th rename
(``DEFTRANSFER_TEST_KILL_AFTER_RENAME=k``, a test-only hook of :mod:`deftransfer.io.commit`;
0: after writing the commit record, before any rename), for every k. The runs are forked
from the pre-imported parent of tests/zygote.py (real processes, without an interpreter's
start-up each).
"""

from __future__ import annotations

import filecmp
import json
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest
from conftest import bend, icosphere, write_obj_text

from deftransfer.cli import main
from deftransfer.commands import run_correspond, run_transfer
from deftransfer.io import atomic
from deftransfer.io.commit import KILL_VARIABLE, Staging, finish_interrupted_commits

POSES = ("p0", "p1", "p2", "p3")  # the earlier run had the first three


@pytest.fixture(scope="module")
def job(tmp_path_factory) -> dict:
    """``earlier/``: a correspondence and the old results of POSES; ``new/``: other poses of
    the same names; ``reference/``: ``earlier/`` after the new run, uninterrupted."""
    d = tmp_path_factory.mktemp("finish")
    Vs, Fs = icosphere(2)
    write_obj_text(d / "src.obj", Vs, Fs)
    write_obj_text(d / "tgt.obj", Vs * [1.0, 1.6, 0.7], Fs)
    (d / "m.txt").write_text("".join(f"{i} {i}\n" for i in (0, 1, 2, 3, 7)))
    for folder, amount in (("old", 0.05), ("new", 0.3)):
        (d / folder).mkdir()
        for i, name in enumerate(POSES):
            write_obj_text(d / folder / f"{name}.obj", bend(Vs, amount * (i + 1)), Fs)
    earlier = d / "earlier"
    run_correspond(d / "src.obj", d / "tgt.obj", d / "m.txt", out_dir=earlier)
    run_transfer([d / "old" / f"{n}.obj" for n in POSES[:3]], out_dir=earlier)
    reference = d / "reference"
    shutil.copytree(earlier, reference)
    assert main(transfer_argv(d, reference)) == 0
    return {"dir": d, "earlier": earlier, "reference": reference}


def transfer_argv(d: Path, out: Path) -> list[str]:
    return ["transfer", "--poses", *(str(d / "new" / f"{n}.obj") for n in POSES), "--out",
            str(out), "-q"]


def same_folders(a: Path, b: Path) -> list[str]:
    """Names of the files that differ between the folders (or are in one only)."""
    names = {p.name for p in a.iterdir()} | {p.name for p in b.iterdir()}
    return sorted(n for n in names if not ((a / n).is_file() and (b / n).is_file()
                                           and filecmp.cmp(a / n, b / n, shallow=False)))


def test_the_uninterrupted_run_replaces_every_old_file(job):
    changed = same_folders(job["earlier"], job["reference"])
    assert {f"{n}.obj" for n in POSES} | {f"{n}.html" for n in POSES} | {"index.html"} <= set(
        changed)


def test_kill_9_after_each_rename_then_view_gives_the_new_run(job, zygote, tmp_path):
    renames = 2 * len(POSES) + 3  # OBJs, pose pages, reference, animation, index
    for k in range(renames + 1):
        out = tmp_path / f"k{k}"
        shutil.copytree(job["earlier"], out)
        killed = zygote.spawn(transfer_argv(job["dir"], out), **{KILL_VARIABLE: str(k)})
        killed.communicate(timeout=120)
        assert killed.returncode == -signal.SIGKILL, (k, killed.stderr_path.read_text())
        (staging,) = atomic.staging_folders(out)
        assert len(atomic.commit_record(staging)) == renames
        viewed = zygote.spawn(["view", str(out)])
        stdout, stderr = viewed.communicate(timeout=120)
        assert viewed.returncode == 0, (k, stderr)
        assert stdout == f"{out.resolve() / 'index.html'}\n"
        assert stderr == (f"deftransfer: note: {out}: finished putting in place "
                          f"{renames - k} files of an earlier run that was stopped "
                          "while it wrote them\n" if k < renames else "")
        assert same_folders(out, job["reference"]) == [], k
        assert atomic.staging_folders(out) == []


def killed_correspond(job, zygote, out: Path, markers: tuple[int, ...]) -> bytes:
    """``out``: a copy of the earlier results into which another correspondence (with
    ``markers``, i:i) was killed before its first rename; returns the correspondence file
    that is still there."""
    d = job["dir"]
    shutil.copytree(job["earlier"], out)
    marker_file = d / f"m-{out.name}.txt"
    marker_file.write_text("".join(f"{i} {i}\n" for i in markers))
    killed = zygote.spawn(["correspond", d / "src.obj", d / "tgt.obj", marker_file, "--out",
                           out, "-q"], **{KILL_VARIABLE: "0"})
    killed.communicate(timeout=120)
    assert killed.returncode == -signal.SIGKILL
    return (out / "correspondence.npz").read_bytes()


def test_a_transfer_after_a_killed_correspond_reads_the_new_correspondence(job, zygote,
                                                                           tmp_path):
    d, out = job["dir"], tmp_path / "out"
    old = killed_correspond(job, zygote, out, (0, 1, 2, 3, 7, 9))
    assert main(transfer_argv(d, out)) == 0
    assert (out / "correspondence.npz").read_bytes() != old
    with np.load(out / "correspondence.npz") as z:
        assert len(z["markers"]) == 6


def test_a_correspondence_in_another_folder_is_finished_before_it_is_read(job, zygote, tmp_path,
                                                                           capsys):
    d, other = job["dir"], tmp_path / "other"
    old = killed_correspond(job, zygote, other, (0, 1, 2, 3, 7, 11))
    argv = transfer_argv(d, tmp_path / "out")
    assert main([*argv, "--correspondence", str(other / "correspondence.npz")]) == 0
    assert f"{other}: finished putting in place" in capsys.readouterr().err
    assert (other / "correspondence.npz").read_bytes() != old
    assert atomic.staging_folders(other) == []
    # the transfer read the finished correspondence: a run on it now gives the same results
    assert main([*transfer_argv(d, tmp_path / "again"), "--correspondence",
                 str(other / "correspondence.npz")]) == 0
    assert same_folders(tmp_path / "out", tmp_path / "again") == []


def test_only_dead_recorded_commits_are_finished_and_unrecorded_ones_removed(tmp_path):
    def dead_staging(name: str, files: dict[str, bytes], record=None) -> Path:
        staging = tmp_path / f"{atomic.STAGING_PREFIX}{name}"
        staging.mkdir()
        (staging / ".lock").write_bytes(b"")
        for file, data in files.items():
            (staging / file).write_bytes(data)
        if record is not None:
            (staging / atomic.COMMIT_RECORD).write_text(json.dumps(
                {"format": atomic.COMMIT_FORMAT, "renames": record}))
        return staging

    unrecorded = dead_staging("a", {"1-x.obj": b"# deftransfer x"})
    dead_staging("b", {"1-y.obj": b"# deftransfer y", "2-index.html": b"deftransfer i"},
                 [["1-y.obj", "y.obj"], ["2-index.html", "index.html"]])
    live = dead_staging("c", {"1-z.obj": b"# deftransfer z"}, [["1-z.obj", "z.obj"]])
    fd = os.open(live / ".lock", os.O_RDWR)
    try:
        assert atomic.lock_file(fd)  # a running process owns it
        assert finish_interrupted_commits(tmp_path) == [tmp_path / "y.obj",
                                                        tmp_path / "index.html"]
        assert (tmp_path / "index.html").read_bytes() == b"deftransfer i"
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
            [unrecorded.name, live.name, "y.obj", "index.html"])
        with Staging() as stage:  # the next write removes the dead unrecorded one
            stage.add(tmp_path / "w.obj", b"# deftransfer w")
            stage.commit()
        assert not unrecorded.exists() and live.exists()
    finally:
        os.close(fd)
    assert finish_interrupted_commits(tmp_path) == [tmp_path / "z.obj"]  # its owner is gone


def test_a_damaged_record_is_no_record(tmp_path):
    staging = tmp_path / f"{atomic.STAGING_PREFIX}x"
    staging.mkdir()
    for text in ("{", '{"format": "other", "renames": []}',
                 json.dumps({"format": atomic.COMMIT_FORMAT, "renames": [["../a", "b"]]}),
                 json.dumps({"format": atomic.COMMIT_FORMAT, "renames": [["a", "/etc/b"]]})):
        (staging / atomic.COMMIT_RECORD).write_text(text)
        assert atomic.commit_record(staging) is None
    assert finish_interrupted_commits(tmp_path) == []

"""Commits that finish: a run killed during the renames of its commit is completed by the
next command on the folder (``view`` included), so the folder holds every result, page
and index of that run, never a mix of two runs.

The committing process kills itself (SIGKILL) right after its k-th rename, for every k
(0: once its commit record is written, before any rename), through the library's
file-system seam (:data:`deftransfer.output.filesystem.FILES`, replaced in the child). The runs are
forked from the pre-imported parent of tests/zygote.py (real processes, without an
interpreter's start-up each).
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
from helpers import write_sphere_job

from deftransfer.cli import main
from deftransfer.commands import run_correspond, run_transfer
from deftransfer.output import atomic
from deftransfer.output.commit import Staging, finish_interrupted_commits

# The earlier run had the first two: the commits replace two results and add one, so a
# kill comes between two replacements and between a replacement and a new file.
POSES = ("p0", "p1", "p2")


@pytest.fixture(scope="module")
def job(tmp_path_factory) -> dict:
    """``earlier/``: a correspondence and the old results of POSES; ``new/``: other poses of
    the same names; ``reference/``: ``earlier/`` after the new run, uninterrupted."""
    d = write_sphere_job(tmp_path_factory.mktemp("finish"), poses={
        f"{folder}/{name}": amount * (i + 1)
        for folder, amount in (("old", 0.05), ("new", 0.3)) for i, name in enumerate(POSES)})
    earlier = d / "earlier"
    run_correspond(d / "src.obj", d / "tgt.obj", d / "m.txt", out_dir=earlier)
    run_transfer([d / "old" / f"{n}.obj" for n in POSES[:-1]], out_dir=earlier)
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
        killed = zygote.spawn(transfer_argv(job["dir"], out), kill={"renames": k})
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
                           out, "-q"], kill={"renames": 0})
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


# --------------------------------------------------------------------------------------
# Every kill point of every kind of commit: one-file formats, a correspondence, a batch
# record (a commit into two folders)


def tree(folder: Path) -> dict[str, bytes]:
    """The visible files under ``folder`` -> their bytes (staging folders left out)."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not any(part.startswith(".deftransfer")
                                       for part in p.relative_to(folder).parts)}


def test_kill_9_in_a_commit_of_one_file_formats_then_view_gives_the_new_run(job, zygote,
                                                                            tmp_path):
    d = job["dir"]
    argv = [*transfer_argv(d, Path("OUT")), "--format", "glb,pc2,npz"]
    reference = tmp_path / "reference"
    shutil.copytree(job["earlier"], reference)
    assert main([str(reference) if a == "OUT" else a for a in argv]) == 0
    renames = 3 + len(POSES) + 3  # glb, pc2, npz, pose pages, reference, animation, index
    for k in range(renames + 1):
        out = tmp_path / f"k{k}"
        shutil.copytree(job["earlier"], out)
        killed = zygote.spawn([out if a == "OUT" else a for a in argv], kill={"renames": k})
        killed.communicate(timeout=120)
        assert killed.returncode == -signal.SIGKILL, (k, killed.stderr_path.read_text())
        (staging,) = atomic.staging_folders(out)
        assert len(atomic.commit_record(staging)) == renames
        viewed = zygote.spawn(["view", out])
        assert viewed.communicate(timeout=120)[0] == f"{out.resolve() / 'index.html'}\n"
        assert same_folders(out, reference) == [] and atomic.staging_folders(out) == [], k
        assert main([str(out) if a == "OUT" else a for a in argv]) == 0  # a rerun completes
        assert same_folders(out, reference) == [], k


def test_kill_9_in_a_correspondence_commit_then_view_gives_the_new_one(job, zygote, tmp_path):
    d = job["dir"]
    (d / "m6.txt").write_text("".join(f"{i} {i}\n" for i in (0, 1, 2, 3, 7, 9)))
    argv = ["correspond", d / "src.obj", d / "tgt.obj", d / "m6.txt", "--out", "OUT", "-q"]
    reference = tmp_path / "reference"
    shutil.copytree(job["earlier"], reference)
    assert main([str(reference) if a == "OUT" else str(a) for a in argv]) == 0
    assert {"correspondence.npz", "correspondence.html"} <= set(
        same_folders(job["earlier"], reference))
    for k in range(2 + 1):  # correspondence.npz, correspondence.html
        out = tmp_path / f"k{k}"
        shutil.copytree(job["earlier"], out)
        killed = zygote.spawn([out if a == "OUT" else a for a in argv], kill={"renames": k})
        killed.communicate(timeout=120)
        assert killed.returncode == -signal.SIGKILL, (k, killed.stderr_path.read_text())
        assert zygote.spawn(["view", out]).communicate(timeout=120)[0] == (
            f"{out.resolve() / 'index.html'}\n")
        assert same_folders(out, reference) == [] and atomic.staging_folders(out) == [], k
        assert main([str(out) if a == "OUT" else str(a) for a in argv]) == 0
        assert same_folders(out, reference) == [], k


def test_kill_9_in_a_batch_commit_leaves_old_or_new_results_and_record(tmp_path, zygote):
    """A batch transfer's commit spans two folders (``<clip>.pc2`` and its record in the
    target's folder, the OBJs in ``<clip>/``), decided by one record: killed at any point,
    then any command on the folder, it holds the old results and record or the new ones;
    a rerun completes (and gives those new ones)."""
    from helpers import write_manifest

    from deftransfer.batch import Outcome, batch_jobs, correspondence_task, transfer_task
    from deftransfer.io.manifest import read_manifest

    manifest = write_manifest(tmp_path / "in", {"run": 3}, targets=("tall",))
    (corr_job,), (first,) = batch_jobs(read_manifest(manifest), tmp_path / "earlier")
    done = Outcome(target="tall", clip="correspondence", status="done")
    assert correspondence_task(corr_job).status == "done"
    assert transfer_task(first, done).status == "done"
    write_manifest(tmp_path / "in", {"run": 4}, targets=("tall",))  # 4 frames now
    # the kill points: the first folder's record written (the run/ folder's), not the
    # deciding one; then all written, and after each rename: run.pc2, 4 OBJs, the record
    points = [{"records": 1}] + [{"renames": k} for k in range(6 + 1)]
    for i, point in enumerate(points):
        out = tmp_path / f"o{i}"
        shutil.copytree(tmp_path / "earlier", out)
        old = tree(out)
        (_,), (job,) = batch_jobs(read_manifest(manifest), out)
        killed = zygote.spawn([], kill=point, call=(transfer_task, (job, done)))
        killed.communicate(timeout=120)
        assert killed.returncode == -signal.SIGKILL, (point, killed.stderr_path.read_text())
        zygote.spawn(["view", out / "tall"]).communicate(timeout=120)  # (no index: exit 2)
        after = tree(out)
        assert transfer_task(job, done).status == "done"  # a rerun completes
        new = tree(out)
        assert not list(out.rglob(".deftransfer-*")), point
        assert "tall/run/run-0004.obj" in new and "tall/run/run-0004.obj" not in old
        assert after == (old if "records" in point else new), point

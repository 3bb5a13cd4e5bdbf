import filecmp
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import (
    ROOT,
    assert_consistent,
    assert_one_line_error,
    links,
    restore,
    run_cli,
    snapshot,
    temporaries,
    transfer_argv,
    write_sphere_job,
)

from deftransfer.cli import main
from deftransfer.commands import run_correspond, run_transfer
from deftransfer.errors import OutputError
from deftransfer.output import Staging, atomic
from deftransfer.output.commit import finish_interrupted_commits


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


# --------------------------------------------------------------------------------------
# Crashes and concurrent runs: the folder is always consistent (helpers.assert_consistent).
# Real processes are killed (SIGKILL at seeded random moments, and at seeded rename counts
# inside the commit) and run side by side: children forked from one parent that has
# imported the package (tests/zygote.py).

SEED = 20261216


def test_kill_9_at_random_moments_leaves_a_consistent_folder(clip_job, zygote, run_seconds,
                                                             tmp_path):
    """SIGKILL at seeded random renames of the commit and at seeded random times."""
    rng = random.Random(SEED)
    poses = clip_job["poses"][2:10]
    n_renames = 2 * len(poses) + 3  # OBJs, pose pages, reference, animation, index
    cases = [("rename", k) for k in sorted(rng.sample(range(1, n_renames + 1), 4))]
    cases += [("time", rng.uniform(0.05, 0.9) * run_seconds) for _ in range(3)]
    seen = set()
    for i, (how, when) in enumerate(cases):
        out = tmp_path / f"o{i}"
        shutil.copytree(clip_job["earlier"], out)
        old_index = (out / "index.html").read_bytes()
        if how == "rename":
            child = zygote.spawn(transfer_argv(out, poses), kill={"renames": when})
        else:
            child = zygote.spawn(transfer_argv(out, poses))
            time.sleep(when)
            child.kill()
        child.communicate(timeout=60)
        if how == "rename":
            assert child.returncode == -signal.SIGKILL, (how, when, child.returncode)
        seen.add(assert_consistent(out, old_index, [p.stem for p in poses]))
        # A kill between a staging folder's mkdir and its owner lock leaves a young
        # .deftransfer-new-* that no run may take for dead before it is a minute old (its
        # owner might be alive, about to lock it): let that minute pass.
        for young in out.glob(".deftransfer-new-*"):
            os.utime(young, (time.time() - 120, time.time() - 120))
        # the next good run completes the folder and removes what the killed one left
        assert main(transfer_argv(out, poses)) == 0
        assert assert_consistent(out, old_index, [p.stem for p in poses]) == "new"
        assert temporaries(out) == [], (how, when)
    assert "old" in seen  # some kills came before the index was replaced


def test_two_concurrent_transfers_keep_each_other_in_the_index(clip_job, zygote, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(clip_job["earlier"], out)
    a, b = clip_job["poses"][2:9], clip_job["poses"][9:16]
    children = [zygote.spawn(transfer_argv(out, a)), zygote.spawn(transfer_argv(out, b))]
    for child in children:
        _, err = child.communicate(timeout=60)
        assert child.returncode == 0, err
    hrefs = set(links(out / "index.html"))
    assert {f"{p.stem}.html" for p in clip_job["poses"]} <= hrefs
    assert all((out / h).is_file() for h in hrefs) and temporaries(out) == []


def test_index_merges_a_run_that_committed_while_another_was_computing(clip_job, tmp_path,
                                                                       monkeypatch):
    """Run B stages its files, run A commits meanwhile, then B commits: B's index
    lists A's poses (it is built under the folder lock at commit time)."""
    out = tmp_path / "out"
    shutil.copytree(clip_job["earlier"], out)
    staged, a_done = threading.Event(), threading.Event()
    real_commit = Staging.commit

    def commit(self):
        if threading.current_thread().name == "B":
            staged.set()
            assert a_done.wait(60)
        return real_commit(self)

    monkeypatch.setattr(Staging, "commit", commit)
    errors = []

    def run_b():
        try:
            run_transfer(clip_job["poses"][9:12], out_dir=out)
        except BaseException as err:  # reported below
            errors.append(err)

    b = threading.Thread(target=run_b, name="B")
    b.start()
    assert staged.wait(60)
    run_transfer(clip_job["poses"][2:5], out_dir=out)
    a_done.set()
    b.join(60)
    assert not errors
    hrefs = set(links(out / "index.html"))
    assert {f"{p.stem}.html" for p in clip_job["poses"][2:5] + clip_job["poses"][9:12]} <= hrefs


#: A child's first lines: it prints "waiting" each time its folder's lock is held by
#: another (commit.lock_file refuses it), so that a test waits for that state.
TELLS_WAITING = ("from deftransfer.output import commit\n"
                 "real = commit.lock_file\n"
                 "def told(fd, **kw):\n"
                 "    got = real(fd, **kw)\n"
                 "    if not got: print('waiting', flush=True)\n"
                 "    return got\n"
                 "commit.lock_file = told\n")


def test_folder_lock_serialises_processes(tmp_path):
    """A second process is refused the lock the first holds, waits, and takes it once the
    first lets go."""
    from deftransfer.output.commit import folder_lock

    code = TELLS_WAITING + ("import sys\n"
                            "with commit.folder_lock(sys.argv[1]): print('locked', flush=True)\n")
    with folder_lock(tmp_path):
        child = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], cwd=ROOT,
                                 stdout=subprocess.PIPE, text=True)
        assert child.stdout.readline() == "waiting\n"  # refused while this one holds it
    *waited, last = child.communicate(timeout=30)[0].splitlines()
    assert child.returncode == 0 and last == "locked" and set(waited) <= {"waiting"}
    assert sorted(os.listdir(tmp_path)) == []  # the lock file goes with the last holder


def test_a_stop_as_the_lock_is_taken_leaves_no_lock_file(clip_job, tmp_path, capsys,
                                                         monkeypatch):
    """SIGTERM the moment a run takes its folder's lock is raised once the lock is
    counted: the run stops with its one line and lets go of the lock, file and all (a
    stop raised before the ``finally`` left ``.deftransfer.lock`` behind)."""
    from deftransfer.output import commit

    real = commit.lock_file

    def taken_then_stopped(fd, **kwargs):
        taken = real(fd, **kwargs)
        os.kill(os.getpid(), signal.SIGTERM)
        return taken

    monkeypatch.setattr(commit, "lock_file", taken_then_stopped)
    out = tmp_path / "out"
    shutil.copytree(clip_job["earlier"], out)
    poses = clip_job["poses"][2:4]
    code = main(["transfer", "--poses", *map(str, poses), "--out", str(out), "-q", "--no-html"])
    assert code == 143
    assert capsys.readouterr() == ("", "deftransfer: terminated (SIGTERM)\n")
    assert temporaries(out) == []


def test_a_stop_ends_the_wait_for_another_runs_lock(tmp_path):
    """SIGTERM while a run waits for the lock another process holds stops it at once,
    with its one line, and leaves the holder's lock file to the holder."""
    from deftransfer.output.commit import LOCK_NAME, folder_lock

    code = TELLS_WAITING + ("import sys; from deftransfer.cli import main\n"
                            "sys.exit(main(['correspond', *sys.argv[1:]]))\n")
    job = write_sphere_job(tmp_path / "job")
    out = tmp_path / "out"
    out.mkdir()
    with folder_lock(out):
        child = subprocess.Popen(
            [sys.executable, "-c", code, str(job / "src.obj"), str(job / "tgt.obj"),
             str(job / "m.txt"), "--out", str(out), "-q"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        guard = threading.Timer(60, child.kill)  # (a child that never waits fails, not hangs)
        guard.start()
        try:
            assert child.stdout.readline() == "waiting\n"
        finally:
            guard.cancel()
        child.send_signal(signal.SIGTERM)
        _, err = child.communicate(timeout=60)
        assert (child.returncode, err) == (143, "deftransfer: terminated (SIGTERM)\n")
        assert sorted(os.listdir(out)) == [LOCK_NAME]  # the holder's
    assert sorted(os.listdir(out)) == []


def test_results_are_flushed_before_they_are_renamed(tmp_path, monkeypatch):
    """Every staged file is fsync'ed before the renames (power loss keeps old or new)."""
    synced, order = set(), []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.add(os.fstat(fd).st_ino),
                                                 real_fsync(fd))[1])

    def replace(a, b):
        order.append(os.stat(a).st_ino in synced)
        return real_replace(a, b)

    monkeypatch.setattr(os, "replace", replace)
    with Staging() as stage:
        for i in range(3):
            stage.add(tmp_path / f"r{i}.obj", b"# deftransfer")
        stage.add(tmp_path / "index.html", None, last=lambda: b"deftransfer index")
        stage.commit()
    assert order == [True] * 4


def test_interrupted_staging_leaves_nothing(tmp_path):
    with pytest.raises(KeyboardInterrupt), Staging() as stage:
        stage.add(tmp_path / "out" / "a.obj", b"x")
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("failing", ["pose_html", "index_html", "plotly_js_bytes"])
def test_failure_while_writing_leaves_earlier_results(inputs, earlier, tmp_path, capsys,
                                                      monkeypatch, failing):
    """An error after some results are staged (a page, the shared plotly.js) writes nothing."""
    from deftransfer import web

    calls = []

    def broken(*args, **kwargs):
        calls.append(failing)
        if failing != "pose_html" or len(calls) == 2:  # the second pose page fails
            raise OutputError("disk full (simulated)")
        return original(*args, **kwargs)

    original = getattr(web, failing)
    monkeypatch.setattr(web, failing, broken)
    before = snapshot(earlier)
    # New names, so any result that got through would show up as a new file.
    poses = [shutil.copy(inputs / p, tmp_path / q) for p, q in (("p2.obj", "q1.obj"),
                                                                ("p1.obj", "q2.obj"))]
    code, stdout, err = run_cli(["transfer", "--poses", *poses, "--out", earlier, "-q"], capsys)
    after = snapshot(earlier)
    if after != before:  # put back for the next tests, then fail
        restore(earlier, before)
    assert_one_line_error(code, stdout, err, r"disk full \(simulated\)")
    assert calls and after == before


# Commits that finish: a run killed during the renames of its commit is completed by the
# next command on the folder (``view`` included), so the folder holds every result, page and
# index of that run, never a mix of two runs. The committing process kills itself (SIGKILL)
# right after its k-th rename, for every k (0: once its commit record is written, before any
# rename), through the library's file-system seam
# (:data:`deftransfer.output.filesystem.FILES`, replaced in the child). The runs are forked
# from the pre-imported parent of tests/zygote.py (real processes, without an interpreter's
# start-up each).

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
    assert main(transfer_argv(reference, new_poses(d))) == 0
    return {"dir": d, "earlier": earlier, "reference": reference}


def new_poses(d: Path) -> list[Path]:
    """The job's new poses (``job``), in the order of POSES."""
    return [d / "new" / f"{n}.obj" for n in POSES]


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
        killed = zygote.spawn(transfer_argv(out, new_poses(job["dir"])), kill={"renames": k})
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
    assert main(transfer_argv(out, new_poses(d))) == 0
    assert (out / "correspondence.npz").read_bytes() != old
    with np.load(out / "correspondence.npz") as z:
        assert len(z["markers"]) == 6


def test_a_correspondence_in_another_folder_is_finished_before_it_is_read(job, zygote, tmp_path,
                                                                           capsys):
    d, other = job["dir"], tmp_path / "other"
    old = killed_correspond(job, zygote, other, (0, 1, 2, 3, 7, 11))
    argv = transfer_argv(tmp_path / "out", new_poses(d))
    assert main([*argv, "--correspondence", str(other / "correspondence.npz")]) == 0
    assert f"{other}: finished putting in place" in capsys.readouterr().err
    assert (other / "correspondence.npz").read_bytes() != old
    assert atomic.staging_folders(other) == []
    # the transfer read the finished correspondence: a run on it now gives the same results
    assert main([*transfer_argv(tmp_path / "again", new_poses(d)), "--correspondence",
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
    argv = [*transfer_argv(Path("OUT"), new_poses(d)), "--format", "glb,pc2,npz"]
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

import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time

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
from deftransfer.commands import run_transfer
from deftransfer.errors import OutputError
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


def test_folder_lock_serialises_processes(tmp_path):
    """A second process waits for the lock the first holds."""
    from deftransfer.output.commit import folder_lock

    code = ("import sys, time; from deftransfer.output.commit import folder_lock\n"
            "print('waiting', flush=True); t = time.perf_counter()\n"
            "with folder_lock(sys.argv[1]): print(time.perf_counter() - t)\n")
    with folder_lock(tmp_path):
        child = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], cwd=ROOT,
                                 stdout=subprocess.PIPE, text=True)
        assert child.stdout.readline() == "waiting\n"
        time.sleep(0.8)
        assert child.poll() is None  # still waiting
    waited = float(child.communicate(timeout=30)[0])
    assert waited > 0.4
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

    code = ("import sys; from deftransfer.cli import main\n"
            "from deftransfer.output import commit\n"
            "real = commit.lock_file\n"
            "def told(fd, **kw):\n"
            "    got = real(fd, **kw)\n"
            "    if not got: print('waiting', flush=True)\n"
            "    return got\n"
            "commit.lock_file = told\n"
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

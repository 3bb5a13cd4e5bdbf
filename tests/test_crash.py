"""Crashes, signals and concurrent runs: an output folder is always consistent.

The invariant checked after every crash: ``index.html`` is either the one from
before the run (byte-identical) or a complete new one listing the run's poses;
every link of it is a file in the folder; every result file is complete (OBJs
read back, pages end as pages); the next good run leaves no temporary file.

Real processes are killed (SIGKILL at seeded random moments, and at seeded rename
counts inside the commit), interrupted (SIGINT, SIGTERM) and run side by side: children
forked from one parent that has imported the package (tests/zygote.py).
"""

from __future__ import annotations

import html
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from helpers import ROOT, write_sphere_job

from deftransfer.cli import main
from deftransfer.commands import run_correspond, run_transfer
from deftransfer.io import read_obj
from deftransfer.output.atomic import STAGING_PREFIX, remove_stale_temporaries
from deftransfer.output.commit import Staging

SEED = 20261216
MARKERS = [0, 1, 2, 3, 7]

@pytest.fixture(scope="module")
def job(tmp_path_factory) -> dict:
    """A sphere job: correspondence and two poses in ``earlier/``, 16 more poses."""
    d = write_sphere_job(tmp_path_factory.mktemp("crash"),
                         poses={f"poses/k{i:02d}": 0.05 * i for i in range(16)})
    poses = [d / "poses" / f"k{i:02d}.obj" for i in range(16)]
    earlier = d / "earlier"
    run_correspond(d / "src.obj", d / "tgt.obj", d / "m.txt", out_dir=earlier)
    run_transfer(poses[:2], out_dir=earlier)
    return {"dir": d, "earlier": earlier, "poses": poses}


def links(index: Path) -> list[str]:
    return [html.unescape(h) for h in re.findall(r'<a href="([^"]*)"', index.read_text())]


def temporaries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir()
                  if p.name.startswith(".deftransfer") or p.name.endswith(".part"))


def assert_consistent(out: Path, old_index: bytes, new_poses: list[str]) -> str:
    """The folder invariant; returns "old" or "new" (which index is there)."""
    index = out / "index.html"
    data = index.read_bytes()
    which = "old" if data == old_index else "new"
    hrefs = links(index)
    assert hrefs and all((out / h).is_file() for h in hrefs), (which, hrefs)
    if which == "new":
        assert {f"{p}.html" for p in new_poses} <= set(hrefs)
        assert data.endswith(b"</html>\n")
    for page in out.glob("*.html"):
        assert page.read_bytes().endswith(b"</html>\n"), page
    for obj in out.glob("*.obj"):
        assert len(read_obj(obj).V) == 162, obj
    return which


def transfer_argv(job: dict, out: Path, poses: list[Path]) -> list[str]:
    return [str(a) for a in ["transfer", "--poses", *poses, "--out", out, "-q"]]


# --------------------------------------------------------------------------------------
# kill -9


@pytest.fixture(scope="module")
def run_seconds(job, zygote, tmp_path_factory) -> float:
    """How long a child takes to transfer the 16 poses, at the shortest of two runs (the
    signals' moments are drawn as seeded fractions of it, to come while the run works)."""
    times = []
    for _ in range(2):
        out = tmp_path_factory.mktemp("timed") / "out"
        shutil.copytree(job["earlier"], out)
        t0 = time.perf_counter()
        child = zygote.spawn(transfer_argv(job, out, job["poses"]))
        _, err = child.communicate(timeout=60)
        assert child.returncode == 0, err
        times.append(time.perf_counter() - t0)
    return min(times)


def test_kill_9_at_random_moments_leaves_a_consistent_folder(job, zygote, run_seconds, tmp_path):
    """SIGKILL at seeded random renames of the commit and at seeded random times."""
    rng = random.Random(SEED)
    poses = job["poses"][2:10]
    n_renames = 2 * len(poses) + 3  # OBJs, pose pages, reference, animation, index
    cases = [("rename", k) for k in sorted(rng.sample(range(1, n_renames + 1), 4))]
    cases += [("time", rng.uniform(0.05, 0.9) * run_seconds) for _ in range(3)]
    seen = set()
    for i, (how, when) in enumerate(cases):
        out = tmp_path / f"o{i}"
        shutil.copytree(job["earlier"], out)
        old_index = (out / "index.html").read_bytes()
        if how == "rename":
            child = zygote.spawn(transfer_argv(job, out, poses), kill={"renames": when})
        else:
            child = zygote.spawn(transfer_argv(job, out, poses))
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
        assert main(transfer_argv(job, out, poses)) == 0
        assert assert_consistent(out, old_index, [p.stem for p in poses]) == "new"
        assert temporaries(out) == [], (how, when)
    assert "old" in seen  # some kills came before the index was replaced


# --------------------------------------------------------------------------------------
# SIGTERM and SIGINT


@pytest.mark.parametrize(("sig", "code", "line"), [
    pytest.param(signal.SIGTERM, 143, "deftransfer: terminated (SIGTERM)", id="SIGTERM"),
    pytest.param(signal.SIGINT, 130, "deftransfer: interrupted (SIGINT)", id="SIGINT"),
])
def test_sigterm_and_sigint_exit_cleanly(job, zygote, run_seconds, tmp_path, sig, code, line):
    rng = random.Random(SEED + sig)
    poses = job["poses"]
    stopped = 0
    for i in range(3):
        out = tmp_path / f"o{i}"
        shutil.copytree(job["earlier"], out)
        old_index = (out / "index.html").read_bytes()
        child = zygote.spawn(transfer_argv(job, out, poses))
        time.sleep(rng.uniform(0.05, 0.35) * run_seconds)
        child.send_signal(sig)
        _, stderr = child.communicate(timeout=60)
        if child.returncode == 0:  # finished before the signal came: nothing to check
            continue
        assert child.returncode == code, stderr
        assert stderr == line + "\n", stderr
        assert temporaries(out) == []
        assert_consistent(out, old_index, [p.stem for p in poses])
        stopped += 1
    assert stopped >= 2, stopped  # the signal comes while the run works, most times


def test_signals_wait_for_the_renames_of_a_commit(job, tmp_path, capsys, monkeypatch):
    """SIGTERM during the renames takes effect after the last one (all or nothing)."""
    out = tmp_path / "out"
    shutil.copytree(job["earlier"], out)
    poses = job["poses"][2:7]
    renamed = []
    real = os.replace

    def replace(a, b):
        if not renamed:
            os.kill(os.getpid(), signal.SIGTERM)  # arrives at the first rename
        renamed.append(Path(b).name)
        return real(a, b)

    monkeypatch.setattr(os, "replace", replace)
    code = main(["transfer", "--poses", *map(str, poses), "--out", str(out), "-q", "--no-html"])
    monkeypatch.undo()
    assert code == 143
    assert capsys.readouterr() == ("", "deftransfer: terminated (SIGTERM)\n")
    assert sorted(renamed) == [f"{p.stem}.obj" for p in poses]
    assert all(len(read_obj(out / name).V) == 162 for name in renamed)
    assert temporaries(out) == []


def test_a_signal_during_an_import_stops_the_run_after_the_import(job, tmp_path, capsys,
                                                                  monkeypatch):
    """SIGTERM while a module is imported is raised once the import is over, never inside
    it: orjson's initialisation (plotly's JSON engine, imported by the first page) reads a
    null pointer if the import it makes of zoneinfo fails, and a stop raised there killed
    the run with SIGSEGV (exit -11, no message)."""
    from deftransfer import commands

    (tmp_path / "stop_probe.py").write_text(
        "import signal\nsignal.raise_signal(signal.SIGTERM)\nfinished = True\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "stop_probe", raising=False)
    real = commands.run_transfer

    def importing_first(*args, **kwargs):
        __import__("stop_probe")  # the signal comes inside this import
        return real(*args, **kwargs)

    monkeypatch.setattr(commands, "run_transfer", importing_first)
    out = tmp_path / "out"
    shutil.copytree(job["earlier"], out)
    old_index = (out / "index.html").read_bytes()
    poses = job["poses"][2:7]
    code = main(["transfer", "--poses", *map(str, poses), "--out", str(out), "-q", "--no-html"])
    assert code == 143
    assert capsys.readouterr() == ("", "deftransfer: terminated (SIGTERM)\n")
    assert getattr(sys.modules.get("stop_probe"), "finished", False), "stopped inside the import"
    assert temporaries(out) == []
    assert_consistent(out, old_index, [p.stem for p in poses])


# --------------------------------------------------------------------------------------
# Concurrent runs into one folder


def test_two_concurrent_transfers_keep_each_other_in_the_index(job, zygote, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(job["earlier"], out)
    a, b = job["poses"][2:9], job["poses"][9:16]
    children = [zygote.spawn(transfer_argv(job, out, a)), zygote.spawn(transfer_argv(job, out, b))]
    for child in children:
        _, err = child.communicate(timeout=60)
        assert child.returncode == 0, err
    hrefs = set(links(out / "index.html"))
    assert {f"{p.stem}.html" for p in job["poses"]} <= hrefs
    assert all((out / h).is_file() for h in hrefs) and temporaries(out) == []


def test_index_merges_a_run_that_committed_while_another_was_computing(job, tmp_path,
                                                                       monkeypatch):
    """Run B stages its files, run A commits meanwhile, then B commits: B's index
    lists A's poses (it is built under the folder lock at commit time)."""
    out = tmp_path / "out"
    shutil.copytree(job["earlier"], out)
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
            run_transfer(job["poses"][9:12], out_dir=out)
        except BaseException as err:  # reported below
            errors.append(err)

    b = threading.Thread(target=run_b, name="B")
    b.start()
    assert staged.wait(60)
    run_transfer(job["poses"][2:5], out_dir=out)
    a_done.set()
    b.join(60)
    assert not errors
    hrefs = set(links(out / "index.html"))
    assert {f"{p.stem}.html" for p in job["poses"][2:5] + job["poses"][9:12]} <= hrefs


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


# --------------------------------------------------------------------------------------
# Stale temporary files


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


def test_a_signal_that_library_code_wraps_still_stops_cleanly(tmp_path, capsys, monkeypatch):
    """SIGTERM landing while a class is set up (as when plotly imports narwhals for a
    page) comes out as a RuntimeError on Python 3.11; it is a stop all the same."""
    import deftransfer.commands

    class Attribute:
        def __set_name__(self, owner, name):
            os.kill(os.getpid(), signal.SIGTERM)

    def correspond_while_a_class_is_made(*args, **kwargs):
        class Owner:  # noqa: F841
            value = Attribute()

    monkeypatch.setattr(deftransfer.commands, "run_correspond", correspond_while_a_class_is_made)
    code = main(["correspond", "src.obj", "tgt.obj", "markers.yml", "--out",
                 str(tmp_path / "out"), "-q"])
    assert code == 143
    assert capsys.readouterr().err == "deftransfer: terminated (SIGTERM)\n"

"""deftransfer batch on the real Dask engine: a scheduler and two worker processes on
localhost (one cluster for the module), and the local-cluster path.

Every batch result is compared byte for byte with ``deftransfer correspond`` and
``deftransfer transfer`` run alone on the same target and clip.
"""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from faults import ERRNOS, Counting, Failing, folder_state, seam
from helpers import DEMO, ROOT, free_port, run_cli, write_manifest

from deftransfer import batch
from deftransfer.batch import CORRESPONDENCE_ROW, run_batch
from deftransfer.output.atomic import STAGING_PREFIX

# For the tests that run Dask (those on the module's cluster skip in its fixture); the
# others run without it. Found, not imported: the worker that does not run this file does
# not import Dask.
needs_dask = pytest.mark.skipif(importlib.util.find_spec("distributed") is None,
                                reason='Dask is not installed: pip install "deftransfer[batch]"')


@pytest.fixture(scope="module")
def demo_correspondence(tmp_path_factory) -> bytes:
    """``deftransfer correspond`` run alone on the demo's source, target and markers: the
    correspondence.npz of every target of the manifests here (they differ only in their
    constraints, which the correspondence does not see)."""
    from deftransfer.cli import main

    out = tmp_path_factory.mktemp("alone")
    assert main([str(a) for a in ("correspond", DEMO / "source.obj", DEMO / "target.obj",
                                  DEMO / "markers.yml", "--out", out, "--no-html",
                                  "-q")]) == 0
    return (out / "correspondence.npz").read_bytes()


def sequential(tmp_path: Path, manifest: Path, clips: dict, capsys, correspondence: bytes, *,
               targets=("tall", "still"), formats="pc2,obj") -> Path:
    """The manifest's targets and clips run one by one with correspond and transfer, as
    a user would: ``seq/<target>/`` with the correspondence (``correspondence``, the
    bytes of :func:`demo_correspondence`), ``seq/<target>/<clip>/`` with that clip's
    results."""
    seq = tmp_path / "seq"
    for target in targets:
        corr = seq / target
        corr.mkdir(parents=True)
        (corr / "correspondence.npz").write_bytes(correspondence)
        for clip in clips:
            poses = (sorted(DEMO.glob("source-walk/walk_0[0-3].obj")) if clip == "walk"
                     else [manifest.parent / f"{clip}.pc2"])
            still = ["--still"] if target == "still" else []
            code, _, err = run_cli(["transfer", "--poses", *poses, "--correspondence",
                                    corr / "correspondence.npz", "--out", corr / clip,
                                    "--format", formats, "--fps", "12", "--no-html", "-q",
                                    *still], capsys)
            assert code == 0, err
    return seq


def assert_same_results(out: Path, seq: Path, clips: dict, *, targets=("tall", "still"),
                        objs: bool = True) -> None:
    """Every file of the batch equals the sequential run's, and nothing is missing."""
    for target in targets:
        assert (out / target / "correspondence.npz").read_bytes() == \
            (seq / target / "correspondence.npz").read_bytes()
        for clip in clips:
            alone = seq / target / clip
            assert (out / target / f"{clip}.pc2").read_bytes() == \
                (alone / "target.pc2").read_bytes(), (target, clip)
            names = sorted(p.name for p in alone.glob("*.obj"))
            assert bool(names) == objs
            assert sorted(p.name for p in (out / target / clip).glob("*.obj")) == names
            for name in names:
                assert (out / target / clip / name).read_bytes() == \
                    (alone / name).read_bytes(), (target, clip, name)
        leftovers = [p for p in (out / target).rglob("*") if p.name.startswith(STAGING_PREFIX)]
        assert not leftovers


def statuses(report) -> dict:
    return {(row.target, row.clip): row.status for row in report.rows}


@needs_dask
def test_local_cluster(tmp_path):
    manifest = write_manifest(tmp_path / "in", {"run": 2}, targets=("tall",), formats=("pc2",))
    # One worker, not the default of one per core: the count is the one asked for.
    report = run_batch(manifest, out_dir=tmp_path / "out", workers=1)
    assert report.workers == 1 and set(statuses(report).values()) == {"done"}
    assert (tmp_path / "out" / "tall" / "run.pc2").is_file()


def test_workers_are_for_a_local_cluster_only(tmp_path, capsys):
    manifest = write_manifest(tmp_path / "in", {"run": 2}, targets=("tall",))
    code, _, err = run_cli(["batch", manifest, "--workers", "2", "--scheduler",
                            "tcp://127.0.0.1:1"], capsys)
    assert code == 2 and err.splitlines()[-1] == (
        "deftransfer: error: the number of workers is for a local cluster; a cluster reached "
        "by its scheduler has its own workers: give one or the other (--workers, --scheduler)")


@needs_dask
def test_an_unreachable_scheduler_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(batch, "CONNECT_TIMEOUT", 0.5)
    manifest = write_manifest(tmp_path / "in", {"run": 2}, targets=("tall",))
    code, _, err = run_cli(["batch", manifest, "--out", tmp_path / "out", "--scheduler",
                            f"tcp://127.0.0.1:{free_port()}"], capsys)
    assert code == 2 and len(err.splitlines()) == 1
    assert "cannot reach the Dask scheduler" in err and err.endswith("(--scheduler)\n")


def test_without_dask_batch_says_how_to_get_it(tmp_path):
    manifest = write_manifest(tmp_path / "in", {"run": 2}, targets=("tall",))
    code = ("import sys; sys.modules['distributed'] = sys.modules['dask'] = None; "
            "from deftransfer.cli import main; sys.exit(main(sys.argv[1:]))")
    done = subprocess.run([sys.executable, "-c", code, "batch", str(manifest), "--out",
                           str(tmp_path / "out")], env={**os.environ, "PYTHONPATH": str(ROOT)},
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        'deftransfer: error: deftransfer batch needs Dask (dask.distributed): '
        'pip install "deftransfer[batch]"']


def test_a_failing_write_of_a_transfer_task_is_its_rows_one_line(tmp_path, monkeypatch):
    """A batch's transfer task whose every write, fsync or replace fails in turn
    (tests/faults.py): its error is its row's one line, and its folder (results and
    record) stays as it was."""
    from deftransfer.batch import Outcome, batch_jobs, correspondence_task, transfer_task
    from deftransfer.io.manifest import read_manifest

    manifest = write_manifest(tmp_path / "in", {"run": 3}, targets=("tall",))
    (corr_job,), (job,) = batch_jobs(read_manifest(manifest), tmp_path / "out")
    done = Outcome(target="tall", clip="correspondence", status="done")
    assert correspondence_task(corr_job).status == "done"
    assert transfer_task(job, done).status == "done"
    before = folder_state(tmp_path / "out")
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
            assert folder_state(tmp_path / "out") == before, (operation, n)
            runs += 1
    assert runs >= 10


# --------------------------------------------------------------------------------------
# On the module's cluster (started by the first of these; the killed worker's test last)


def test_batch_on_a_cluster_equals_the_commands_run_alone(tmp_path, dask_cluster, capsys,
                                                         demo_correspondence):
    clips = {"run": 5, "walk": 4}
    manifest = write_manifest(tmp_path / "in", clips)
    code, out, err = run_cli(["batch", manifest, "--out", tmp_path / "out", "--scheduler",
                              dask_cluster], capsys)
    assert code == 0, err
    assert "batch: 6/6 tasks" in err  # one bar over the tasks (plain lines off a terminal)
    assert out.splitlines()[0].split() == ["target", "clip", "status", "frames", "seconds"]
    assert "tall    run             done         5" in out
    assert "batch: 6 done, 0 up to date, 0 failed (2 workers)" in out
    assert_same_results(tmp_path / "out", sequential(tmp_path, manifest, clips, capsys,
                                                       demo_correspondence), clips)


def test_rerun_skips_what_is_done_and_touching_an_input_redoes_it(tmp_path, dask_cluster):
    manifest = write_manifest(tmp_path / "in", {"run": 3, "jump": 2}, targets=("tall",),
                              formats=("pc2",))
    out = tmp_path / "out"
    first = run_batch(manifest, out_dir=out, scheduler=dask_cluster)
    assert set(statuses(first).values()) == {"done"}
    again = run_batch(manifest, out_dir=out, scheduler=dask_cluster)
    assert set(statuses(again).values()) == {"up to date"} and again.workers == 0
    assert [row.frames for row in again.rows] == [0, 3, 2]  # from the records
    os.utime(manifest.parent / "jump.pc2")  # newer than its result: redone alone
    (out / "tall" / "run.pc2").unlink()  # a recorded file gone
    redone = run_batch(manifest, out_dir=out, scheduler=dask_cluster)
    assert statuses(redone) == {("tall", CORRESPONDENCE_ROW): "up to date",
                                ("tall", "run"): "done", ("tall", "jump"): "done"}
    forced = run_batch(manifest, out_dir=out, scheduler=dask_cluster, force=True)
    assert set(statuses(forced).values()) == {"done"}


def test_a_failing_clip_is_reported_and_the_others_go_on(tmp_path, dask_cluster, capsys):
    manifest = write_manifest(tmp_path / "in", {"run": 2, "bad": -2}, targets=("tall",),
                              formats=("pc2",))
    code, out, err = run_cli(["batch", manifest, "--out", tmp_path / "out", "--scheduler",
                              dask_cluster, "-q"], capsys)
    assert code == 2
    assert [line for line in err.splitlines() if "error" in line] == [
        f"deftransfer: error: tall/bad: {manifest.parent / 'bad.pc2'}: has 10 vertices, "
        "the source reference (source.obj) has 2036; a point cache must be of the reference mesh"]
    assert "tall    bad             failed" in out and "tall    run             done" in out
    assert (tmp_path / "out" / "tall" / "run.pc2").is_file()
    assert not (tmp_path / "out" / "tall" / "bad.pc2").exists()


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="kills a worker with SIGKILL")
def test_a_worker_killed_mid_task_is_survived(tmp_path, dask_cluster, capsys,
                                              demo_correspondence):
    """The batch runs here (the CLI in process); a thread watches the cluster and kills
    the worker running the long clip once its results are in the staging folder. (The
    last test on the cluster: its nanny restarts the worker for nobody.)"""
    import threading

    import distributed

    clips = {"long": 300, "run": 3}
    manifest = write_manifest(tmp_path / "in", clips, targets=("tall",), formats=("pc2",))
    staged = tmp_path / "out" / "tall"
    killed: dict = {}

    def executing(dask_worker) -> list[str]:  # nested: sent by value, the workers run it
        """The keys a worker runs now (not those queued on it)."""
        return [str(task.key) for task in dask_worker.state.executing]

    def kill_the_long_clips_worker() -> None:
        with distributed.Client(dask_cluster) as client:
            deadline = time.monotonic() + 60
            busy = []
            while time.monotonic() < deadline and not busy:  # a worker running the long clip
                busy = [w for w, keys in client.run(executing).items()
                        if any(k.startswith("transfer-tall-long-") for k in keys)]
                time.sleep(0.02)
            killed["busy"] = bool(busy)
            # Into it: its results are being written to the staging folder (a state, not
            # a time: about 0.7 s before its commit here, more on a busy machine).
            while busy and time.monotonic() < deadline and not any(
                    staged.glob(f"{STAGING_PREFIX}*/*long.pc2")):
                time.sleep(0.01)
            killed["staged"] = any(staged.glob(f"{STAGING_PREFIX}*/*long.pc2"))
            if killed["busy"] and killed["staged"]:
                os.kill(client.run(os.getpid, workers=busy)[busy[0]], signal.SIGKILL)
                killed["committed"] = (staged / "long.pc2").exists()

    watcher = threading.Thread(target=kill_the_long_clips_worker)
    watcher.start()
    try:
        code, out, err = run_cli(["batch", manifest, "--out", tmp_path / "out", "--scheduler",
                                  dask_cluster, "-q"], capsys)
    finally:
        watcher.join(timeout=120)
    assert killed["busy"], "the long clip never ran"
    assert killed["staged"], "the long clip wrote nothing"
    assert killed["committed"] is False  # killed before its commit
    assert code == 0, err
    assert "tall    long            done       300" in out
    seq = sequential(tmp_path, manifest, clips, capsys, demo_correspondence,
                     targets=("tall",), formats="pc2")
    assert_same_results(tmp_path / "out", seq, clips, targets=("tall",), objs=False)

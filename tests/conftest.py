"""The tests' fixtures: the CLI jobs, made from the builders of tests/helpers.py, the
session's browser and forking parent, a Dask cluster, and the reference data's expensive
steps, each made once."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from helpers import (
    DATA,
    ROOT,
    bend,
    free_port,
    icosphere,
    write_obj_text,
    write_sphere_job,
)

# Blender runs the scripts in tests/blender itself (they import bpy); pytest must not import
# them for doctests.
collect_ignore_glob = ["blender/*.py"]

#: The test files that take longest (Chromium pages, Blender, the ARKit template, the
#: reference meshes, a Dask cluster, killed runs), longest first: they run first, so that
#: with ``-n auto --dist loadfile`` the shorter files fill in around them and the run ends
#: with short ones on every worker. (xdist's own order, the files with the most tests
#: first, put most of these in the second half: test_commands_arkit, 6 tests, was the
#: 42nd file of 95.) The arkit_head fixture's builder, test_blender_addon, comes well
#: before its other reader. A file not named here keeps its place after them.
LONGEST_FIRST = (
    "test_picker.py", "test_blender_addon.py", "test_output_filesystem.py", "test_batch.py",
    "test_browser.py", "test_data.py", "test_commands_arkit.py", "test_output_commit.py",
    "test_portability.py", "test_commands_demo.py", "test_diagnostics.py", "test_cli.py",
    "test_pieces.py", "test_correspondence.py",
    "test_browser_blendshapes.py", "test_blender.py", "test_io_input_files.py",
    "test_commands_transfer.py", "test_transfer.py", "test_linalg.py",
)


def pytest_configure(config):
    # (keep the order of pytest_collection_modifyitems: xdist would sort the files by
    # their number of tests)
    if getattr(config.option, "loadscopereorder", None):
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config, items):
    """The files of LONGEST_FIRST first, in its order; each file's tests in their order."""
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


@pytest.fixture
def sphere():
    return icosphere(2)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def job(tmp_path):
    """A sphere source with two poses, an ellipsoid target, markers in three formats and a
    config; files in tmp_path/in."""
    d = tmp_path / "in"
    d.mkdir()
    Vs, Fs = icosphere(2)
    Vt, Ft = icosphere(3)
    Vt = Vt * [1.0, 1.6, 0.7]
    write_obj_text(d / "src.obj", Vs, Fs)
    write_obj_text(d / "tgt.obj", Vt, Ft, extra="# target\n")
    (d / "poses").mkdir()
    for i in (1, 2):
        write_obj_text(d / "poses" / f"p{i}.obj", bend(Vs, 0.4 * i), Fs)
    idx = [0, 1, 2, 3, 7]
    (d / "markers.yml").write_text("markers:\n" + "".join(f'  - "{i}:{i}"\n' for i in idx))
    (d / "markers.txt").write_text("".join(f"{i} {i}  # m\n" for i in idx))
    (d / "markers.cons").write_text(f"{len(idx)}\n" + "".join(f"{i}, {i}\n" for i in idx))
    (d / "job.yml").write_text(
        "source:\n  reference: src.obj\n  poses: [poses/p1.obj, poses/p2.obj]\n"
        "target:\n  reference: tgt.obj\nmarkers: markers.yml\n"
    )
    return d


@pytest.fixture(scope="session")
def inputs(tmp_path_factory) -> Path:
    """A sphere source (162 vertices) with two poses, an ellipsoid target, markers, a
    config, and a good correspondence in ``corr/``. Shared: tests copy what they change."""
    from deftransfer.commands import run_correspond

    d = write_sphere_job(tmp_path_factory.mktemp("inputs"), markers="m.yml",
                         poses={"p1": 0.4, "p2": 0.8})
    (d / "job.yml").write_text(
        "source:\n  reference: src.obj\n  poses: [p1.obj, p2.obj]\n"
        "target:\n  reference: tgt.obj\nmarkers: m.yml\n"
    )
    run_correspond(d / "src.obj", d / "tgt.obj", d / "m.yml", out_dir=d / "corr", html=False)
    return d


@pytest.fixture(scope="module")
def earlier(inputs, tmp_path_factory) -> Path:
    """A folder holding a complete earlier result (correspondence, poses, pages).

    Shared by the tests that expect a run to leave it alone; a test that changes it
    anyway puts it back (see :func:`assert_fails_cleanly`). Tests whose runs succeed
    copy it first."""
    from deftransfer.commands import run_correspond, run_transfer

    out = tmp_path_factory.mktemp("earlier")
    run_correspond(inputs / "src.obj", inputs / "tgt.obj", inputs / "m.yml", out_dir=out)
    run_transfer([inputs / "p1.obj", inputs / "p2.obj"], out_dir=out)
    return out


@pytest.fixture(scope="session")
def face_job():
    """The ICT FaceKit's expressions and another identity (scripts/face_case.py), their
    correspondence, and ``transferred(still, pair_weight) -> (solver, results)``: each
    made once for the tests that use them."""
    import sys
    from types import SimpleNamespace

    from deftransfer import Transfer, correspond
    from deftransfer.settings import Constraints

    if str(ROOT / "scripts") not in sys.path:
        sys.path.insert(0, str(ROOT / "scripts"))
    from face_case import build_face_case

    case = build_face_case(DATA / "ict-face")
    corr = correspond(V_source=case.V_source, F_source=case.F_source, V_target=case.V_target,
                      F_target=case.F_target, markers=case.markers)
    made = {}

    def transferred(still, pair_weight):
        if (still, pair_weight) not in made:
            solver = Transfer(V_source=case.V_source, F_source=case.F_source,
                              V_target=case.V_target, F_target=case.F_target,
                              pairs=corr.pairs, markers=corr.markers,
                              similarity=corr.similarity, constraints=Constraints(still=still),
                              pair_weight=pair_weight)
            made[still, pair_weight] = solver, solver.transfer_many(case.source_poses)
        return made[still, pair_weight]

    return SimpleNamespace(case=case, corr=corr, transferred=transferred)


@pytest.fixture(scope="session")
def arkit_head(tmp_path_factory) -> Path:
    """``deftransfer arkit`` on :func:`~helpers.head_with_parts`'s head (its coordinates
    float32, as Blender holds them) with :func:`~helpers.template_markers`: the folder
    with ``head.obj``, ``markers.yml`` and the run's ``out/`` (correspondence.npz and the
    shapes as head.glb, head.npz and, with usd-core, head.usd). The template's
    correspondence is the slow step (its 26.7k vertices): made once for the whole run
    (:func:`~helpers.made_once`), for test_commands_arkit and test_blender_addon."""
    import importlib.util

    from helpers import head_with_parts, made_once, template_markers

    from deftransfer.cli import main
    from deftransfer.errors import caught_warnings

    def build(d: Path) -> None:
        head = head_with_parts(d / "head.obj", float32=True)
        markers = template_markers(head, d / "markers.yml")
        formats = "glb,npz" + (",usd" if importlib.util.find_spec("pxr") else "")
        with caught_warnings():  # (not a head as the template's: its proportions, markers)
            assert main(["arkit", str(head), "--markers", str(markers), "--out",
                         str(d / "out"), "--format", formats, "--no-html", "-q"]) == 0

    return made_once(tmp_path_factory, "arkit-head", build)


@pytest.fixture(scope="session")
def chromium():
    """One headless Chromium (browser_util.launch) for the session's browser tests; they
    open pages through browser_util.OpenedPage, which reuses the tabs closed pages gave
    back (so a file that keeps one page open at a time opens a new tab once). Skips
    without Playwright or Chromium."""
    from browser_util import launch, missing_reason

    reason = missing_reason()
    if reason:
        pytest.skip(f"browser tests: {reason}")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = launch(p)
        yield browser
        browser.close()


@pytest.fixture(scope="session")
def zygote(tmp_path_factory):
    """One pre-imported parent (tests/zygote.py) that forks the CLI runs tests kill."""
    from zygote import Zygote

    parent = Zygote(tmp_path_factory.mktemp("zygote"))
    yield parent
    parent.close()


@pytest.fixture(scope="session")
def clip_job(tmp_path_factory) -> dict:
    """A sphere job: its correspondence and two poses transferred in ``earlier/``, 16
    more poses (the runs the tests of the commit and of the signals kill and stop)."""
    from deftransfer.commands import run_correspond, run_transfer

    d = write_sphere_job(tmp_path_factory.mktemp("clip"),
                         poses={f"poses/k{i:02d}": 0.05 * i for i in range(16)})
    poses = [d / "poses" / f"k{i:02d}.obj" for i in range(16)]
    earlier = d / "earlier"
    run_correspond(d / "src.obj", d / "tgt.obj", d / "m.txt", out_dir=earlier)
    run_transfer(poses[:2], out_dir=earlier)
    return {"dir": d, "earlier": earlier, "poses": poses}


@pytest.fixture(scope="session")
def run_seconds(clip_job, zygote, tmp_path_factory) -> float:
    """How long a child takes to transfer the 16 poses, at the shortest of two runs (the
    signals' moments are drawn as seeded fractions of it, to come while the run works)."""
    import shutil
    import time

    from helpers import transfer_argv

    times = []
    for _ in range(2):
        out = tmp_path_factory.mktemp("timed") / "out"
        shutil.copytree(clip_job["earlier"], out)
        t0 = time.perf_counter()
        child = zygote.spawn(transfer_argv(out, clip_job["poses"]))
        _, err = child.communicate(timeout=60)
        assert child.returncode == 0, err
        times.append(time.perf_counter() - t0)
    return min(times)


# --------------------------------------------------------------------------------------
# deftransfer batch: the bundled demo as a small cast, and a real Dask cluster


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """The address of a running Dask cluster: ``dask scheduler`` and two ``dask worker``
    processes on localhost (one thread each, no dashboard, no memory limit as in
    batch's local cluster), importing this checkout's deftransfer; stopped after the
    module's tests. Their event loops' health tick is 1 s, not 20 ms: idle, the three
    processes then use about half the CPU (it only times warnings of a blocked loop). The
    workers have no nanny (no test needs one restarted: the killed worker's test is the
    module's last on the cluster) and no profiler (it samples their threads every 10 ms
    for the dashboard: idle, 35 ms CPU a second a worker, 5 ms without)."""
    import subprocess
    import sys

    distributed = pytest.importorskip("distributed")
    logs = tmp_path_factory.mktemp("dask")
    address = f"tcp://127.0.0.1:{free_port()}"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]),
        "DASK_DISTRIBUTED__ADMIN__TICK__INTERVAL": "1s",
        "DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED": "False"}
    commands = [["scheduler", "--host", "127.0.0.1", "--port", address.rsplit(":", 1)[1]]]
    commands += [["worker", address, "--nthreads", "1", "--host", "127.0.0.1",
                  "--memory-limit", "0", "--no-nanny", "--local-directory", str(logs / f"w{i}")]
                 for i in range(2)]
    procs = []
    try:
        for i, command in enumerate(commands):
            with open(logs / f"{i}.log", "wb") as log:
                procs.append(subprocess.Popen(
                    [sys.executable, "-m", "dask", *command, "--no-dashboard"], env=env,
                    stdout=log, stderr=subprocess.STDOUT, cwd=logs))
        with distributed.Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
        yield address
    finally:  # the workers first: without a scheduler they would wait for it to come back
        for proc in reversed(procs):
            proc.terminate()
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()


# --------------------------------------------------------------------------------------
# The reference data's expensive steps, made once per session (so once per xdist worker)
# for the test files that share them


@pytest.fixture(scope="session")
def horse_camel_corr(tmp_path_factory):
    """Horse -> camel (../shared/data/sumner): its config, both meshes and their
    correspondence with the default settings, every step solved directly (no warm-started
    PCG, whichever backend ``auto`` picks; made once for the whole run:
    :func:`~helpers.made_once`). Request it from tests marked with ``needs_data`` for
    these files."""
    import pickle
    from types import SimpleNamespace

    from helpers import made_once

    from deftransfer import correspond
    from deftransfer.io import read_config, read_obj

    config = read_config(DATA / "sumner" / "markers-horse-camel.yml")
    horse, camel = read_obj(config.source_reference), read_obj(config.target_reference)

    def build(d: Path) -> None:
        corr = correspond(V_source=horse.V, F_source=horse.F, V_target=camel.V,
                          F_target=camel.F, markers=config.markers, warm_start=False)
        (d / "correspondence.pickle").write_bytes(pickle.dumps(corr))

    made = made_once(tmp_path_factory, "horse-camel", build)
    corr = pickle.loads((made / "correspondence.pickle").read_bytes())
    return SimpleNamespace(config=config, horse=horse, camel=camel, corr=corr)


@pytest.fixture(scope="session")
def cat_lion_run(tmp_path_factory):
    """``run_config`` of cat -> lion (../shared/data/sumner) with the default settings:
    its folder ``out`` (read only), its ``comparison`` with the paper's lion poses, and
    the correspondence it wrote (``stored``, a StoredCorrespondence); made once for the
    whole run (:func:`~helpers.made_once`). Request it from tests marked with
    ``needs_data`` for these files."""
    import json
    from types import SimpleNamespace

    from helpers import made_once

    from deftransfer.commands import run_config
    from deftransfer.io import load_correspondence
    from deftransfer.settings import Given

    def build(d: Path) -> None:
        _, _, comparison = run_config(DATA / "sumner" / "markers-cat-lion.yml",
                                      out_dir=d / "out", given=Given(output={"html": False}))
        (d / "comparison.json").write_text(json.dumps(comparison))

    made = made_once(tmp_path_factory, "cat-lion", build)
    return SimpleNamespace(out=made / "out",
                           comparison=json.loads((made / "comparison.json").read_text()),
                           stored=load_correspondence(made / "out" / "correspondence.npz"))

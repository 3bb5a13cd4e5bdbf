"""Small meshes built in code, the CLI job they make, and access to the reference data in
../shared/data."""

from __future__ import annotations

import base64
import os
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(os.environ.get("DEFTRANSFER_DATA", ROOT.parent / "shared" / "data"))

# Blender runs the scripts in tests/blender itself (they import bpy); pytest must not import
# them for doctests.
collect_ignore_glob = ["blender/*.py"]

def icosphere(subdivisions: int = 2, radius: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A closed, outward-oriented triangulated sphere."""
    t = (1 + 5**0.5) / 2
    V = np.array(
        [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
         [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float
    )
    F = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    )
    for _ in range(subdivisions):
        edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        mid = len(V) + inv.reshape(3, -1).T  # midpoints of edges (01, 12, 20)
        V = np.vstack([V, V[uniq].mean(axis=1)])
        a, b, c = F.T
        ab, bc, ca = mid.T
        F = np.concatenate(
            [np.stack(x, 1) for x in ([a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca])]
        )
    V = V / np.linalg.norm(V, axis=1, keepdims=True) * radius
    return V, F


def cylinder(
    rings: int = 8, segments: int = 12, height: float = 3.0
) -> tuple[np.ndarray, np.ndarray]:
    """An open tube along y (boundary at both ends)."""
    ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ys = np.linspace(0, height, rings)
    V = np.array([[np.cos(a), y, np.sin(a)] for y in ys for a in ang])
    F = []
    for r in range(rings - 1):
        for s in range(segments):
            a, b = r * segments + s, r * segments + (s + 1) % segments
            c, d = a + segments, b + segments
            F += [[a, c, b], [b, c, d]]
    return V, np.array(F)


def bend(V: np.ndarray, amount: float) -> np.ndarray:
    """A smooth non-rigid deformation: bend about z with a y-dependent angle, plus a bulge."""
    y = V[:, 1]
    ang = amount * y / max(np.ptp(y), 1e-9)
    out = V.copy()
    out[:, 0] = V[:, 0] * np.cos(ang) - V[:, 1] * np.sin(ang)
    out[:, 1] = V[:, 0] * np.sin(ang) + V[:, 1] * np.cos(ang)
    out *= (1 + 0.1 * amount * np.sin(2 * V[:, [2]]))
    return out


def split_face(V: np.ndarray, F: np.ndarray, face: int, height: float):
    """Triangle ``face`` (a, b, c) split at the point ``height`` of the way from the middle
    of ab to c: the piece on ab is a sliver (its relative area ``height`` times the face's;
    zero-area for 0), the two others are regular. The surface and its orientation are
    unchanged; the new vertex is appended."""
    a, b, c = F[face]
    mid = (V[a] + V[b]) / 2
    d = len(V)
    split = np.array([[a, b, d], [b, c, d], [c, a, d]])
    return np.vstack([V, mid + height * (V[c] - mid)]), np.vstack([np.delete(F, face, 0), split])


def sphere_to_ellipsoid(rng: np.random.Generator, *, sliver: float | None = None):
    """A sphere as source, a finer stretched and roughened sphere as target, 12 markers
    (the icosahedron's corners, the same places on both), 3 bent poses.

    With ``sliver``, one face of each mesh is split with :func:`split_face` at that height
    first (the markers stay where they are).
    """
    Vs, Fs = icosphere(2)
    Vt, Ft = icosphere(3)
    Vt = Vt * [1.3, 0.9, 0.7] + 0.01 * rng.standard_normal(Vt.shape)
    if sliver is not None:
        Vs, Fs = split_face(Vs, Fs, 5, sliver)
        Vt, Ft = split_face(Vt, Ft, 0, sliver)
    markers = np.stack([np.arange(0, 12), np.arange(0, 12)], axis=1)
    poses = np.stack([bend(Vs, a) for a in (0.3, 0.6, 0.9)])
    return Vs, Fs, Vt, Ft, markers, poses


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    Q, R = np.linalg.qr(rng.standard_normal((3, 3)))
    Q = Q * np.sign(np.diag(R))
    if np.linalg.det(Q) < 0:
        Q[:, 0] = -Q[:, 0]
    return Q


@pytest.fixture
def sphere():
    return icosphere(2)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


#: A unit cube with quads, texture coordinates, normals and a material.
QUAD_OBJ = """\
# a unit cube with quads, texture coordinates, normals and a material
mtllib cube.mtl
o cube
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 0 0 1
v 1 0 1
v 1 1 1
v 0 1 1
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 -1
vn 0 0 1
vn 0 -1 0
vn 1 0 0
vn 0 1 0
vn -1 0 0
usemtl skin
s off
f 1/1/1 4/4/1 3/3/1 2/2/1
f 5/1/2 6/2/2 7/3/2 8/4/2
f 1/1/3 2/2/3 6/3/3 5/4/3
g side
f 2/1/4 3/2/4 7/3/4 6/4/4
f 3/1/5 4/2/5 8/3/5 7/4/5
f -8/1/6 -4/2/6 -1/3/6 -5/4/6
"""


def write_obj_text(path: Path, V: np.ndarray, F: np.ndarray, extra: str = "") -> Path:
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in V]
    lines += ["f " + " ".join(str(i + 1) for i in f) for f in F]
    path.write_text(extra + "\n".join(lines) + "\n")
    return path


FOLDER = object()  #: for :func:`put`: "make this path a folder"


def put(path: Path, content) -> Path:
    """Write ``content`` (str, bytes, FOLDER, or None for "leave it missing") at ``path``."""
    if content is FOLDER:
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content)
    return path


def needs_data(*relative: str):
    """Skip unless the reference data (../shared/data) has these files."""
    missing = [r for r in relative if not (DATA / r).exists()]
    return pytest.mark.skipif(
        bool(missing),
        reason=f"reference data not found: {DATA / missing[0]} (the ../shared/data folder "
        "beside the project; set DEFTRANSFER_DATA to its path)" if missing else "",
    )


def run_cli(argv: list, capsys) -> tuple[int, str, str]:
    """``main(argv)`` (paths may be Path objects) -> exit code, stdout, stderr."""
    from deftransfer.cli import main

    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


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


#: Icosahedron corners: the same places on every icosphere.
MARKERS = [0, 1, 2, 3, 7]


@pytest.fixture(scope="session")
def inputs(tmp_path_factory) -> Path:
    """A sphere source (162 vertices) with two poses, an ellipsoid target, markers, a
    config, and a good correspondence in ``corr/``. Shared: tests copy what they change."""
    from deftransfer.commands import run_correspond

    d = tmp_path_factory.mktemp("inputs")
    Vs, Fs = icosphere(2)
    write_obj_text(d / "src.obj", Vs, Fs)
    write_obj_text(d / "tgt.obj", Vs * [1.0, 1.6, 0.7], Fs)
    for i in (1, 2):
        write_obj_text(d / f"p{i}.obj", bend(Vs, 0.4 * i), Fs)
    (d / "m.yml").write_text("markers:\n" + "".join(f'  - "{i}:{i}"\n' for i in MARKERS))
    (d / "job.yml").write_text(
        "source:\n  reference: src.obj\n  poses: [p1.obj, p2.obj]\n"
        "target:\n  reference: tgt.obj\nmarkers: m.yml\n"
    )
    run_correspond(d / "src.obj", d / "tgt.obj", d / "m.yml", out_dir=d / "corr", html=False)
    return d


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


# --------------------------------------------------------------------------------------
# deftransfer batch: the bundled demo as a small cast, and a real Dask cluster

DEMO = ROOT / "deftransfer" / "demo"


def write_clip(path: Path, frames: int, *, vertices: int | None = None) -> Path:
    """A pc2 clip of ``frames`` poses of the demo's source: its walk, looped (with
    ``vertices``, a clip of another mesh, which the source cannot take)."""
    import glob

    from deftransfer.io import PoseSet, mesh_from_arrays, pc2_bytes, read_obj

    walk = np.stack([read_obj(p).V for p in sorted(glob.glob(str(DEMO / "source-walk/*.obj")))])
    V = walk[np.arange(frames) % len(walk)]
    if vertices is not None:
        V = V[:, :vertices]
    mesh = mesh_from_arrays(V[0], np.array([[0, 1, 2]]))
    poses = PoseSet(mesh=mesh, V_poses=V, names=tuple(f"f{i}" for i in range(frames)),
                    comments=("",) * frames, name=path.stem)
    path.write_bytes(pc2_bytes(poses))
    return path


def write_manifest(folder: Path, clips: dict, *, targets=("tall", "still"),
                   formats=("pc2", "obj")) -> Path:
    """``folder/batch.yaml``: the demo's source and target (``still`` with
    ``constraints: {still: true}``), the clips ``{name: frames}`` written as pc2 files
    beside it (a negative count: a clip of the wrong mesh), and the walk's first four
    OBJs as the clip ``walk`` when ``clips`` names it."""
    import yaml

    folder.mkdir(parents=True, exist_ok=True)
    entries = []
    for name, frames in clips.items():
        if name == "walk":
            entries.append({"name": "walk", "poses": str(DEMO / "source-walk/walk_0[0-3].obj")})
            continue
        write_clip(folder / f"{name}.pc2", abs(frames), vertices=10 if frames < 0 else None)
        entries.append(f"{name}.pc2")
    manifest = {
        "source": {"reference": str(DEMO / "source.obj")},
        "clips": entries,
        "targets": [{"name": t, "reference": str(DEMO / "target.obj"),
                     "markers": str(DEMO / "markers.yml"),
                     **({"constraints": {"still": True}} if t == "still" else {})}
                    for t in targets],
        "output": {"formats": list(formats), "fps": 12},
    }
    path = folder / "batch.yaml"
    path.write_text(yaml.safe_dump(manifest))
    return path


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """The address of a running Dask cluster: ``dask scheduler`` and two ``dask worker``
    processes on localhost (one thread each, no dashboard, no memory limit as in
    batch's local cluster), importing this checkout's deftransfer; stopped after the
    module's tests. Their event loops' health tick is 1 s, not 20 ms: idle, the three
    processes then use about half the CPU (it only times warnings of a blocked loop)."""
    import subprocess
    import sys

    distributed = pytest.importorskip("distributed")
    logs = tmp_path_factory.mktemp("dask")
    address = f"tcp://127.0.0.1:{free_port()}"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]),
        "DASK_DISTRIBUTED__ADMIN__TICK__INTERVAL": "1s"}
    commands = [["scheduler", "--host", "127.0.0.1", "--port", address.rsplit(":", 1)[1]]]
    commands += [["worker", address, "--nthreads", "1", "--host", "127.0.0.1",
                  "--memory-limit", "0", "--local-directory", str(logs / f"w{i}")]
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


def plotly_array(value) -> np.ndarray:
    """A plotly typed-array spec (or a list) as a numpy array."""
    if isinstance(value, dict) and "bdata" in value:
        dtype = {"f4": np.float32, "f8": np.float64, "u1": np.uint8, "u2": np.uint16,
                 "u4": np.uint32, "i1": np.int8, "i2": np.int16, "i4": np.int32}[value["dtype"]]
        flat = np.frombuffer(base64.b64decode(value["bdata"]), dtype)
        if "shape" in value:
            return flat.reshape([int(n) for n in str(value["shape"]).split(",")])
        return flat
    return np.asarray(value)


# --------------------------------------------------------------------------------------
# The reference data's expensive steps, made once per session (so once per xdist worker)
# for the test files that share them


@pytest.fixture(scope="session")
def horse_camel_corr():
    """Horse -> camel (../shared/data/sumner): its config, both meshes and their
    correspondence with the default settings, every step solved directly (no warm-started
    PCG, whichever backend ``auto`` picks). Request it from tests marked with
    ``needs_data`` for these files."""
    from types import SimpleNamespace

    from deftransfer import correspond
    from deftransfer.io import read_config, read_obj

    config = read_config(DATA / "sumner" / "markers-horse-camel.yml")
    horse, camel = read_obj(config.source_reference), read_obj(config.target_reference)
    corr = correspond(V_source=horse.V, F_source=horse.F, V_target=camel.V, F_target=camel.F,
                      markers=config.markers, warm_start=False)
    return SimpleNamespace(config=config, horse=horse, camel=camel, corr=corr)


@pytest.fixture(scope="session")
def cat_lion_run(tmp_path_factory):
    """``run_config`` of cat -> lion (../shared/data/sumner) with the default settings:
    its folder ``out``, its ``comparison`` with the paper's lion poses, and the
    correspondence it wrote (``stored``, a StoredCorrespondence). Request it from tests
    marked with ``needs_data`` for these files."""
    from types import SimpleNamespace

    from deftransfer.commands import run_config
    from deftransfer.io import load_correspondence
    from deftransfer.settings import Given

    out = tmp_path_factory.mktemp("cat-lion")
    _, _, comparison = run_config(DATA / "sumner" / "markers-cat-lion.yml", out_dir=out,
                                  given=Given(output={"html": False}))
    return SimpleNamespace(out=out, comparison=comparison,
                           stored=load_correspondence(out / "correspondence.npz"))

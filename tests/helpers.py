"""What the tests build and share, as a plain module (``from helpers import ...``):
small meshes made in code, the files of a job, the CLI run in process, the reference
data's folder. Fixtures are in conftest.py, built from these."""

from __future__ import annotations

import base64
import os
import re
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(os.environ.get("DEFTRANSFER_DATA", ROOT.parent / "shared" / "data"))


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


def head_with_parts(path: Path, *, float32: bool = False) -> Path:
    """A small head to pick on, written as OBJ groups: its skin (an ellipsoid, 642
    vertices), two eyes and four teeth inside it; symmetric in x (the face looks +z), with
    no other plane of symmetry. ``float32``: its coordinates rounded to float32 (as
    Blender holds them)."""
    V, F = icosphere(3)
    v, f = icosphere(1)
    parts = [("skin", V * [0.8, 1.0, 0.9], F)]
    parts += [(f"eye {side}", v * 0.13 + [x, 0.25, 0.62], f)
              for side, x in (("L", 0.3), ("R", -0.3))]
    teeth = [v * [0.05, 0.07, 0.04] + [x, -0.4, 0.7 - abs(x) / 2]
             for x in (-0.15, -0.05, 0.05, 0.15)]
    parts.append(("teeth", np.vstack(teeth), np.vstack([f + k * len(v) for k in range(4)])))
    round_ = (lambda P: np.float32(P).astype(np.float64)) if float32 else (lambda P: P)
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for _, P, _ in parts for x, y, z in round_(P)]
    n = 0
    for name, P, Fp in parts:
        lines.append(f"g {name}")
        lines += ["f " + " ".join(str(i + 1 + n) for i in face) for face in Fp]
        n += len(P)
    path.write_text("\n".join(lines) + "\n")
    return path


def made_once(tmp_path_factory, name: str, build) -> Path:
    """The folder ``name`` that ``build(folder)`` fills, made once for the whole test run:
    in the base folder the pytest-xdist workers share (their own base folders' parent), so
    a worker that needs it while another builds it waits for it (the folder's lock) and
    then reads it. A build that fails leaves nothing (the next one tries again)."""
    from deftransfer.output.commit import folder_lock

    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent
    shared = root / "made-once"
    shared.mkdir(exist_ok=True)
    folder = shared / name
    with folder_lock(shared):
        if not folder.is_dir():
            building = shared / f"{name}.building"
            shutil.rmtree(building, ignore_errors=True)
            building.mkdir()
            try:
                build(building)
            except BaseException:
                shutil.rmtree(building, ignore_errors=True)
                raise
            building.rename(folder)
    return folder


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


#: ``python -c PROBE LISTING ARGS...`` runs ``deftransfer ARGS`` as ``python -m deftransfer``
#: does and, at exit, writes the names of every module it imported to LISTING.
_PROBE = """\
import atexit, pathlib, runpy, sys
listing = pathlib.Path(sys.argv[1])
atexit.register(lambda: listing.write_text("\\n".join(sorted(sys.modules))))
sys.argv = ["deftransfer", *sys.argv[2:]]
runpy.run_module("deftransfer", run_name="__main__", alter_sys=True)
"""


def imported_by_cli(argv: list, listing: Path) -> set[str]:
    """The modules a ``deftransfer ARGV`` process (of this checkout) has imported when it
    exits; it must succeed. ``listing``: a file for the list."""
    done = subprocess.run([sys.executable, "-c", _PROBE, str(listing), *map(str, argv)],
                          cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return set(listing.read_text().split())


#: Icosahedron corners: the same places on every icosphere.
MARKERS = [0, 1, 2, 3, 7]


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


def write_sphere_job(d: Path, *, markers: str = "m.txt",
                     poses: dict[str, float] | None = None) -> Path:
    """The sphere job's files in ``d``: the icosphere source ``src.obj``, an ellipsoid
    target ``tgt.obj`` of the same connectivity, the identity markers on the icosahedron's
    corners (:data:`MARKERS`) as ``markers`` (.txt or .yml), and a bent pose
    ``<name>.obj`` per ``poses`` entry ``{name: amount}`` (a path relative to ``d``)."""
    d.mkdir(parents=True, exist_ok=True)
    Vs, Fs = icosphere(2)
    write_obj_text(d / "src.obj", Vs, Fs)
    write_obj_text(d / "tgt.obj", Vs * [1.0, 1.6, 0.7], Fs)
    if markers.endswith(".txt"):
        (d / markers).write_text("".join(f"{i} {i}\n" for i in MARKERS))
    else:
        (d / markers).write_text("markers:\n" + "".join(f'  - "{i}:{i}"\n' for i in MARKERS))
    for name, amount in (poses or {}).items():
        (d / name).parent.mkdir(parents=True, exist_ok=True)
        write_obj_text(d / f"{name}.obj", bend(Vs, amount), Fs)
    return d


# --------------------------------------------------------------------------------------
# Runs that must fail cleanly, and odd meshes written as OBJ files

#: The suffixes of the files a run writes into its folder.
RESULT_SUFFIXES = (".obj", ".npz", ".html")


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (hidden temporary files included) -> its bytes."""
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def restore(folder: Path, files: dict[str, bytes]) -> None:
    """Make ``folder`` hold exactly ``files`` (a :func:`snapshot`) again."""
    shutil.rmtree(folder)
    for name, data in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(data)


def assert_one_line_error(code: int, stdout: str, stderr: str, match: str) -> None:
    assert code == 2, stderr
    assert "Traceback" not in stderr
    lines = stderr.splitlines()
    assert len(lines) == 1 and stderr.endswith("\n"), stderr
    assert lines[0].startswith("deftransfer: error: "), stderr
    assert re.search(match, lines[0]), f"{match!r} not in {lines[0]!r}"
    assert stdout == ""


def assert_fails_cleanly(argv: list, match: str, capsys, tmp_path: Path, earlier: Path) -> None:
    """``argv`` fails with one line matching ``match``: into a fresh folder (which gets
    no file at all) and into the folder holding an earlier result (left byte-identical;
    put back if it is not, so that the next test finds it whole)."""
    fresh = tmp_path / "fresh"
    assert_one_line_error(*run_cli([*argv, "--out", fresh, "-q"], capsys), match)
    assert not fresh.exists() or not any(fresh.rglob("*")), sorted(fresh.rglob("*"))

    before = snapshot(earlier)
    assert any(name.endswith(RESULT_SUFFIXES) for name in before)
    result = run_cli([*argv, "--out", earlier, "-q"], capsys)
    after = snapshot(earlier)
    if after != before:
        restore(earlier, before)
    assert_one_line_error(*result, match)
    assert after == before  # nothing replaced, nothing added, no temporary files


def obj_text(V, polygons, *, vt: bool = False, vn: bool = False, negative: bool = False) -> str:
    """An OBJ file of vertices and polygons, optionally with v/vt/vn corners and
    negative (relative) indices."""
    n = len(V)
    lines = ["# written by tests/helpers.py", "o mesh"]
    lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(V, float).tolist()]
    if vt:
        lines += [f"vt {i / n:.6f} {1 - i / n:.6f}" for i in range(n)]
    if vn:
        lines += ["vn 0 0 1"] * n
    lines.append("usemtl skin")
    for poly in polygons:
        corners = []
        for v in poly:
            i = str(int(v) - n if negative else int(v) + 1)
            corners.append("/".join([i, i if vt else "", i]) if vn else f"{i}/{i}" if vt else i)
        lines.append("f " + " ".join(corners))
    return "\n".join(lines) + "\n"


def transfer_files(
    folder: Path,
    *,
    source: tuple,
    target: tuple,
    markers,
    poses: list,
    source_text: str | None = None,
    target_text: str | None = None,
) -> tuple[np.ndarray, list[str]]:
    """Write the meshes as OBJ files, correspond and transfer them through the pipeline.

    Returns the transferred poses (P, n_t, 3) and the DeftransferWarning messages;
    any other warning (a numpy RuntimeWarning from a division by zero, say) fails.
    """
    folder.mkdir(parents=True, exist_ok=True)
    src = put(folder / "src.obj", source_text or obj_text(*source))
    tgt = put(folder / "tgt.obj", target_text or obj_text(*target))
    (folder / "m.txt").write_text("".join(f"{s} {t}\n" for s, t in markers))
    pose_paths = [put(folder / f"pose{i}.obj", obj_text(P, source[1])) for i, P in enumerate(poses)]
    from deftransfer.commands import run_correspond, run_transfer
    from deftransfer.errors import DeftransferWarning
    from deftransfer.settings import OutputOptions

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run_correspond(src, tgt, folder / "m.txt", out_dir=folder / "out", html=False)
        _, results = run_transfer(pose_paths, out_dir=folder / "out",
                                  output=OutputOptions(html=False))
    other = [w for w in caught if not issubclass(w.category, DeftransferWarning)]
    assert not other, [str(w.message) for w in other]
    assert np.isfinite(results).all()
    return results, [str(w.message) for w in caught]


def rel_error(A: np.ndarray, B: np.ndarray, scale_of: np.ndarray | None = None) -> float:
    """Largest vertex difference, relative to the bounding-box diagonal."""
    from deftransfer.geometry import bbox_diagonal

    return float(np.abs(A - B).max() / bbox_diagonal(B if scale_of is None else scale_of))


# --------------------------------------------------------------------------------------
# A results folder after a crash, a signal or concurrent runs (tests of the commit and
# of the signals)


def links(index: Path) -> list[str]:
    """The links of an index page."""
    import html
    import re

    return [html.unescape(h) for h in re.findall(r'<a href="([^"]*)"', index.read_text())]


def temporaries(folder: Path) -> list[str]:
    """What a run's staging leaves in ``folder`` while it is unfinished."""
    return sorted(p.name for p in folder.iterdir()
                  if p.name.startswith(".deftransfer") or p.name.endswith(".part"))


def assert_consistent(out: Path, old_index: bytes, new_poses: list[str]) -> str:
    """The folder invariant after a crash: ``index.html`` is the one from before the run
    (byte-identical) or a complete new one listing the run's poses; every link of it is
    a file; every result file is complete. Returns "old" or "new" (which index is there)."""
    from deftransfer.io import read_obj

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


def transfer_argv(out: Path, poses: list[Path]) -> list[str]:
    """``deftransfer transfer`` of ``poses`` into ``out``, quietly."""
    return [str(a) for a in ["transfer", "--poses", *poses, "--out", out, "-q"]]


def usd_validation_errors(path: Path) -> list[str]:
    """What every validator usd-core registers finds in ``path`` (errors, warnings and
    notes alike); needs usd-core (pxr)."""
    from pxr import Usd, UsdValidation

    registry = UsdValidation.ValidationRegistry()
    validators = registry.GetOrLoadAllValidators()
    assert len(validators) >= 25  # all of them: usdGeom, usdSkel, usdShade, usdUtils (usdz)...
    found = UsdValidation.ValidationContext(validators).Validate(Usd.Stage.Open(str(path)))
    return [f"{e.GetType()} {e.GetName()}: {e.GetMessage()}" for e in found]


def template_markers(head: Path, path: Path) -> Path:
    """A marker file for ``deftransfer arkit`` on :func:`head_with_parts`'s head: each
    template landmark paired with the skin vertex nearest it once the template's face is
    fitted into the skin's box (and brought to its front)."""
    from deftransfer.io import read_mesh
    from deftransfer.io.template import read_template

    template, target = read_template(), read_mesh(head)
    skin = np.unique(target.F[target.parts.of_triangle == 0])
    face = template.mesh.V[np.unique(template.mesh.F)]
    Q = target.V[skin]
    X = (template.mesh.V[template.landmarks] - face.mean(0)) / np.ptp(face, 0) * np.ptp(Q, 0) \
        + Q.mean(0) + [0, 0, 1]
    nearest = skin[np.argmin(((X[:, None] - Q[None]) ** 2).sum(-1), axis=1)]
    path.write_text("markers:\n" + "".join(
        f'  - "{a}:{b}"\n' for a, b in zip(template.landmarks.tolist(), nearest.tolist(),
                                           strict=True)))
    return path


def parts_mesh(sphere):
    """Two spheres side by side, a material each, named parts (as a glTF scene reads)."""
    from deftransfer.mesh import Mesh, Parts

    V, F = sphere
    of = np.repeat([0, 1], len(F))
    return Mesh(np.vstack([V, V + [3, 0, 0]]), np.vstack([F, F + len(V)]),
                parts=Parts(("left", "right"), of, "mesh"),
                materials=Parts(("metal", "glass"), of, "material"))

"""Hardening: bad input fails cleanly through the CLI, and the meshes people actually have work.

Every user error must end in one line ``deftransfer: error: <file or item>: ...``
(exit code 2, no traceback) and leave no result behind, nor touch an earlier
result in the same folder. Each reader's own table of bad inputs is pinned once,
through the library, in its module's test file (test_io_obj, test_io_markers,
test_io_config, test_io_correspondence_file, test_pipeline); here each kind of
message is run once through the CLI. Odd but valid meshes (degenerate and sliver
triangles, duplicated faces, non-manifold and boundary edges, unreferenced
vertices, several parts, polygons, ``v/vt/vn`` and negative indices, any units)
must transfer sensibly.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import (
    MARKERS,
    ROOT,
    bend,
    cylinder,
    icosphere,
    put,
    random_rotation,
    run_cli,
    split_face,
    write_obj_text,
)

from deftransfer.commands import run_correspond, run_transfer
from deftransfer.errors import DeftransferWarning, MeshError, OutputError
from deftransfer.geometry import bbox_diagonal
from deftransfer.io import load_correspondence, npz_bytes, read_obj
from deftransfer.settings import OutputOptions
from deftransfer.similarity import rest_similarity

RESULT_SUFFIXES = (".obj", ".npz", ".html")


# --------------------------------------------------------------------------------------
# Helpers


@pytest.fixture(scope="module")
def earlier(inputs, tmp_path_factory) -> Path:
    """A folder holding a complete earlier result (correspondence, poses, pages).

    Shared by the tests that expect a run to leave it alone; a test that changes it
    anyway puts it back (see :func:`assert_fails_cleanly`). Tests whose runs succeed
    copy it first."""
    out = tmp_path_factory.mktemp("earlier")
    run_correspond(inputs / "src.obj", inputs / "tgt.obj", inputs / "m.yml", out_dir=out)
    run_transfer([inputs / "p1.obj", inputs / "p2.obj"], out_dir=out)
    return out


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
    lines = ["# written by test_hardening", "o mesh"]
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
    return float(np.abs(A - B).max() / bbox_diagonal(B if scale_of is None else scale_of))


# --------------------------------------------------------------------------------------
# Must fail cleanly: one CLI run per kind of message


def stale_correspondence(inputs: Path, path: Path) -> Path:
    """The good correspondence, recorded for a target whose bytes differ from tgt.obj's."""
    with np.load(inputs / "corr" / "correspondence.npz") as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"][()]))
    meta["target_sha256"] = "0" * 64
    arrays["meta"] = np.array(json.dumps(meta))
    path.write_bytes(npz_bytes(**arrays))
    return path


def failing_run(inputs: Path, tmp: Path, kind: str) -> list:
    """The CLI arguments (all but --out) of a run that fails in the way ``kind`` says."""
    src, tgt, markers = inputs / "src.obj", inputs / "tgt.obj", inputs / "m.yml"
    corr = inputs / "corr" / "correspondence.npz"
    if kind == "missing-source":
        return ["correspond", tmp / "bad.obj", tgt, markers]
    if kind == "bad-line-in-target":
        return ["correspond", src, put(tmp / "bad.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n"),
                markers]
    if kind == "zero-area-source":
        flat = put(tmp / "flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 0 0\nf 1 2 3\nf 2 3 4\n")
        return ["correspond", flat, tgt, put(tmp / "m.txt", "0 0\n")]
    if kind == "marker-yaml":
        return ["correspond", src, tgt, put(tmp / "m.yml", "markers: ['0:0', '1:1'\n")]
    if kind == "marker-out-of-range":
        return ["correspond", src, tgt, put(tmp / "m.yml", "markers: ['0:0', '1:1', '900:2']\n")]
    if kind == "second-pose-of-another-mesh":
        # p1 comes first and is fine: its result must not be written (nor replace p1.obj).
        return ["transfer", "--poses", inputs / "p1.obj",
                write_obj_text(tmp / "fewer.obj", *icosphere(1)), "--correspondence", corr]
    if kind == "truncated-correspondence":
        data = corr.read_bytes()
        return ["transfer", "--poses", inputs / "p1.obj", "--correspondence",
                put(tmp / "truncated.npz", data[: len(data) // 2])]
    if kind == "stale-correspondence":
        return ["transfer", "--poses", inputs / "p1.obj", "--correspondence",
                stale_correspondence(inputs, tmp / "correspondence.npz")]
    if kind == "config-setting":
        for name in ("src.obj", "tgt.obj", "p1.obj", "m.yml"):
            shutil.copy(inputs / name, tmp / name)
        return ["run", put(tmp / "job.yml", "source: {reference: src.obj, poses: [p1.obj]}\n"
                           "target: {reference: tgt.obj}\nmarkers: m.yml\n"
                           "settings: {w_smoth: 2}\n")]
    raise AssertionError(kind)


CLI_FAILURES = [
    ("missing-source", r"bad\.obj: no such mesh file; check the path"),
    ("bad-line-in-target", r"bad\.obj: line 4: vertex index 4 is out of range \(the file has 3 "
     r"vertex records; OBJ indices start at 1\)"),
    ("zero-area-source", r"flat\.obj: every triangle has zero area"),
    ("marker-yaml", r"m\.yml: not valid YAML \(line 2\)"),
    ("marker-out-of-range", r"m\.yml: markers\[2\]: source vertex 900 is out of range \(the "
     r"source mesh has 162 vertices; indices are 0-based\)"),
    ("second-pose-of-another-mesh", r"fewer\.obj: has 42 vertices, the source reference "
     r"\(src\.obj\) has 162; a pose must be the reference mesh re-posed"),
    ("truncated-correspondence", r"truncated\.npz: not a readable correspondence file .*; it "
     r"may be truncated: run deftransfer correspond again"),
    ("stale-correspondence", r"tgt\.obj: the target changed since correspondence\.npz was "
     r"made; run deftransfer correspond again"),
    ("config-setting", r"job\.yml: settings: unknown setting 'w_smoth'"),
]


@pytest.mark.parametrize(("kind", "match"), CLI_FAILURES, ids=[k for k, _ in CLI_FAILURES])
def test_a_user_error_is_one_line_exit_2_and_writes_nothing(inputs, earlier, tmp_path, capsys,
                                                            kind, match):
    assert_fails_cleanly(failing_run(inputs, tmp_path, kind), match, capsys, tmp_path, earlier)


def test_a_user_error_that_changes_the_folder_is_caught_and_the_folder_put_back(
        inputs, earlier, tmp_path, capsys, monkeypatch):
    """The shared earlier folder is only safe to share if a run that wrongly writes into
    it fails the test and is undone."""
    import deftransfer.cli

    before = snapshot(earlier)

    def writes_then_fails(argv):
        if argv[argv.index("--out") + 1] == str(earlier):
            (earlier / "p1.obj").write_text("half-written\n")
        sys.stderr.write("deftransfer: error: m.yml: simulated\n")
        return 2

    monkeypatch.setattr(deftransfer.cli, "main", writes_then_fails)
    with pytest.raises(AssertionError):
        assert_fails_cleanly(["correspond"], r"m\.yml: simulated", capsys, tmp_path, earlier)
    assert snapshot(earlier) == before


def test_an_unreadable_mesh_is_one_line_naming_the_permission(inputs, earlier, tmp_path, capsys):
    bad = put(tmp_path / "locked.obj", (inputs / "src.obj").read_text())
    bad.chmod(0)
    try:
        if os.access(bad, os.R_OK):
            pytest.skip("running as root: chmod 000 does not stop reading (see a-folder)")
        match = r"locked\.obj: cannot read \(Permission denied\); check the file's permissions"
        with pytest.raises(MeshError, match=match):
            read_obj(bad)
        assert_fails_cleanly(["correspond", bad, inputs / "tgt.obj", inputs / "m.yml"], match,
                             capsys, tmp_path, earlier)
    finally:
        bad.chmod(0o644)


def test_transfer_without_a_correspondence_says_to_run_correspond_first(inputs, tmp_path, capsys):
    out = tmp_path / "empty-out"
    code, stdout, err = run_cli(["transfer", "--poses", inputs / "p1.obj", "--out", out, "-q"],
                                capsys)
    assert_one_line_error(code, stdout, err, r"empty-out/correspondence\.npz: no correspondence "
                          r"file; run deftransfer correspond first")
    assert not out.exists()


# --------------------------------------------------------------------------------------
# Must fail cleanly: output folders


def commands(inputs: Path) -> dict[str, list]:
    return {
        "correspond": ["correspond", inputs / "src.obj", inputs / "tgt.obj", inputs / "m.yml"],
        "transfer": ["transfer", "--poses", inputs / "p1.obj", "--correspondence",
                     inputs / "corr" / "correspondence.npz"],
        "run": ["run", inputs / "job.yml"],
    }


@pytest.mark.parametrize(("command", "where"), [("correspond", "is-a-file"),
                                                ("transfer", "under-a-file"),
                                                ("run", "is-a-file"), ("run", "under-a-file")])
def test_output_folder_cannot_be_created(inputs, tmp_path, capsys, command, where):
    blocker = tmp_path / "results"
    blocker.write_text("a regular file, not a folder\n")
    out = blocker if where == "is-a-file" else blocker / "sub" / "dir"
    match = (r"results: is a file, not a folder; choose another output folder with --out"
             if where == "is-a-file" else
             r"results/sub/dir: cannot be created: .*results is a file, not a folder; choose "
             r"another output folder with --out")
    code, stdout, err = run_cli([*commands(inputs)[command], "--out", out, "-q"], capsys)
    assert_one_line_error(code, stdout, err, match)
    assert blocker.read_text() == "a regular file, not a folder\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]  # no stray temp files


def test_read_only_output_folder(inputs, earlier, tmp_path, capsys):
    kept = tmp_path / "kept"
    kept.mkdir()
    kept.chmod(0o555)
    writable = os.access(kept, os.W_OK)
    kept.chmod(0o755)
    if writable:  # before copying the earlier results in
        pytest.skip("running as root: a read-only folder is still writable")
    shutil.copytree(earlier, kept, dirs_exist_ok=True)
    before = snapshot(kept)
    kept.chmod(0o555)
    try:
        code, stdout, err = run_cli([*commands(inputs)["transfer"], "--out", kept, "-q"], capsys)
        assert_one_line_error(code, stdout, err, r"kept: cannot write to this folder \("
                              r"Permission denied\); choose another one with --out")
    finally:
        kept.chmod(0o755)
    assert snapshot(kept) == before


@pytest.mark.parametrize("failing", ["pose_html", "index_html", "write_plotly_js"])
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


def test_results_are_readable_by_others(inputs, tmp_path):
    """Results get the usual permissions (0o666 less the umask), not mkstemp's 0o600."""
    mask = os.umask(0o022)
    os.umask(mask)
    out = tmp_path / "o"
    run_transfer([inputs / "p1.obj"], out_dir=out,
                 correspondence=inputs / "corr" / "correspondence.npz",
                 output=OutputOptions(html=False))
    assert (out / "p1.obj").stat().st_mode & 0o777 == 0o666 & ~mask


# --------------------------------------------------------------------------------------
# Must work: odd meshes


def sphere_with_split_face(height: float, *, face: int = 10):
    """The icosphere with triangle ``face`` split at a new vertex ``height`` (relative)
    above the midpoint of one edge: the piece on that edge is a sliver (zero-area for 0).
    A face with a repeated index is added too. Returns V, F (the new vertex is last)."""
    V, F = icosphere(2)
    a, b, _ = F[face]
    V2, F2 = split_face(V, F, face, height)
    return V2, np.vstack([F2, [[a, a, b]]])


def defect_case(where: str, defective: tuple, clean: tuple):
    """(source, target) meshes with the defect on one side or both."""
    return {"both": (defective, defective), "source": (defective, clean),
            "target": (clean, defective)}[where]


def check_defect_transfer(tmp_path, where, defective, clean, *, tol, tol_extra):
    """Transfer a bend with the defective mesh as source, target or both.

    The clean mesh's vertices are a prefix of the defective one's, so identity
    markers apply and the result must reproduce the pose (exactly with no defect):
    vertices of the clean mesh within ``tol``, the defect's extra vertices within
    ``tol_extra`` (relative to the bounding-box diagonal).
    """
    source, target = defect_case(where, defective, clean)
    n = len(clean[0])
    P = bend(source[0], 0.8)
    (R,), messages = transfer_files(tmp_path, source=source, target=target,
                                    markers=[(i, i) for i in MARKERS], poses=[P])
    expected = bend(target[0], 0.8)
    assert rel_error(R[:n], expected[:n]) < tol
    assert rel_error(R, expected) < tol_extra
    return R


@pytest.mark.parametrize("where", ["both", "source", "target"])
@pytest.mark.parametrize("height", [0.0, 1e-13])
def test_zero_area_triangles(tmp_path, where, height):
    """Exactly and numerically zero-area triangles (and a repeated index) are left out."""
    check_defect_transfer(tmp_path, where, sphere_with_split_face(height), icosphere(2),
                          tol=1e-3, tol_extra=1e-2)


@pytest.mark.parametrize("where", ["both", "source", "target"])
@pytest.mark.parametrize("height", [1e-3, 1e-6, 1e-10])
def test_sliver_triangles(tmp_path, where, height):
    check_defect_transfer(tmp_path, where, sphere_with_split_face(height), icosphere(2),
                          tol=1e-3, tol_extra=1e-2)


def sphere_with_duplicate_and_fin(face: int = 10):
    """The icosphere plus a copy of one face with the opposite orientation, and a fin
    triangle on one of its edges (an edge with three faces: non-manifold)."""
    V, F = icosphere(2)
    a, b, c = F[face]
    normal = np.cross(V[b] - V[a], V[c] - V[a])
    tip = (V[a] + V[b]) / 2 + 0.3 * normal / np.linalg.norm(normal)
    return np.vstack([V, tip]), np.vstack([F, [[a, c, b], [a, b, len(V)]]])


@pytest.mark.parametrize("where", ["both", "source", "target"])
def test_duplicate_faces_and_non_manifold_edges(tmp_path, where):
    check_defect_transfer(tmp_path, where, sphere_with_duplicate_and_fin(), icosphere(2),
                          tol=1e-2, tol_extra=0.1)


def test_open_mesh_with_boundary_edges(tmp_path):
    """Tubes open at both ends: to itself exactly, and to a wider, finer tube."""
    Vs, Fs = cylinder(6, 10)
    P = bend(Vs, 0.8)
    ends = [(0, 0), (5, 5), (50, 50), (55, 55)]
    (R,), messages = transfer_files(tmp_path / "same", source=(Vs, Fs), target=(Vs, Fs),
                                    markers=ends, poses=[P])
    assert rel_error(R, P) < 1e-9 and not messages
    Vt, Ft = cylinder(9, 14)
    Vt = Vt * [1.2, 1.0, 1.2]
    # Rings 0 and 5 (resp. 8) are the ends; segments 0 and 5 (resp. 7) are opposite.
    (R,), messages = transfer_files(tmp_path / "other", source=(Vs, Fs), target=(Vt, Ft),
                                    markers=[(0, 0), (5, 7), (50, 112), (55, 119)], poses=[P])
    expected = bend(Vt, 0.8)  # the same bend of the wider tube
    assert rel_error(Vt, expected) > 0.3  # the bend is large...
    assert rel_error(R, expected) < 0.05  # ...and the result follows it closely
    assert not messages


def with_unreferenced(V, F, at: int, point):
    """Insert a vertex used by no face at index ``at``."""
    V2 = np.insert(V, at, point, axis=0)
    return V2, np.where(F >= at, F + 1, F)


def test_unreferenced_vertices(tmp_path):
    """Vertices in no face, in source and target, get finite positions that move along."""
    V, F = icosphere(2)
    Vs, Fs = with_unreferenced(V, F, 100, [0.0, 0.0, 0.0])  # the sphere's centre
    Vt, Ft = with_unreferenced(V * [1.0, 1.6, 0.7], F, 20, [0.0, 3.0, 0.0])  # above the top
    markers = [(i if i < 100 else i + 1, i if i < 20 else i + 1) for i in MARKERS]
    shift = np.array([2.0, -1.0, 0.5])
    poses = [Vs + shift, bend(Vs, 0.8)]
    R, _ = transfer_files(tmp_path, source=(Vs, Fs), target=(Vt, Ft), markers=markers,
                          poses=poses)
    # A translation moves everything, the unreferenced vertex included, by the same amount
    # (mapped into the target's frame and size by the markers' similarity).
    M = np.array(markers)
    moved = rest_similarity(Vs[M[:, 0]], Vt[M[:, 1]]).similarity.apply_vectors(shift)
    assert rel_error(R[0], Vt + moved) < 1e-9
    # A bend: the loose vertex moves within the range of the mesh's own displacements.
    moved = R[1] - Vt
    used = np.ones(len(Vt), bool)
    used[20] = False
    lo, hi = moved[used].min(0), moved[used].max(0)
    assert (moved[20] >= lo - 1e-9).all() and (moved[20] <= hi + 1e-9).all()
    assert np.linalg.norm(moved[20]) > 0


def two_parts(V, F, offset):
    return np.vstack([V, V + offset]), np.vstack([F, F + len(V)])


def test_several_parts_in_source_and_target(tmp_path):
    """Two spheres (target: coarser ones); each target part follows its source part."""
    VA, FA = icosphere(2)
    VB, FB = icosphere(1)
    offset = np.array([4.0, 0.0, 0.0])
    source, target = two_parts(VA, FA, offset), two_parts(VB, FB, offset)
    markers = [(i, i) for i in MARKERS] + [(len(VA) + i, len(VB) + i) for i in MARKERS]
    R = random_rotation(np.random.default_rng(3))
    move_a, move_b = np.array([0.0, 2.0, 0.0]), np.array([0.0, 0.0, -3.0])
    pose = np.vstack([VA + move_a, VA @ R.T + offset + move_b])  # each part moves rigidly
    (res,), messages = transfer_files(tmp_path, source=source, target=target, markers=markers,
                                      poses=[pose])
    expected = np.vstack([VB + move_a, VB @ R.T + offset + move_b])
    assert rel_error(res, expected) < 1e-9 and not messages


@pytest.mark.parametrize("marked", ["both-parts", "one-part"])
def test_target_cut_in_two_parts(tmp_path, marked):
    """A tube source and the same tube cut in two (the middle ring doubled) as target.

    With markers on both target parts each is placed by its markers; with markers on
    one only, the other is placed by its matched triangles, with a warning.
    """
    Vs, Fs = cylinder(8, 10)
    cut = 4 * 10  # first vertex of ring 4
    lower = Fs[(Fs < cut + 10).all(1)]
    upper = Fs[(Fs >= cut).all(1)]
    Vt = np.vstack([Vs, Vs[cut : cut + 10]])  # ring 4 again, for the upper part
    upper = np.where(upper < cut + 10, upper - cut + len(Vs), upper)
    Ft = np.vstack([lower, upper])
    assert len(np.unique(Ft)) == len(Vt)
    source_of = np.r_[np.arange(len(Vs)), np.arange(cut, cut + 10)]  # target -> source vertex
    markers = [(0, 0), (5, 5), (22, 22)] + ([(75, 75), (79, 79)] if marked == "both-parts" else [])
    P = bend(Vs, 0.8)
    (R,), messages = transfer_files(tmp_path, source=(Vs, Fs), target=(Vt, Ft),
                                    markers=markers, poses=[P])
    if marked == "both-parts":
        assert rel_error(R, P[source_of]) < 1e-9 and not messages
    else:
        assert len(messages) == 1 and "1 of the target's 2 connected parts have no marker" in \
            messages[0]
        assert rel_error(R, P[source_of]) < 1e-2


def tube_polygons(rings: int = 6, segments: int = 8):
    """A closed tube of quads with an n-gon cap at each end."""
    V, _ = cylinder(rings, segments)
    quads = [[r * segments + s, (r + 1) * segments + s, (r + 1) * segments + (s + 1) % segments,
              r * segments + (s + 1) % segments] for r in range(rings - 1) for s in range(segments)]
    bottom = list(range(segments))
    top = list(range((rings - 1) * segments, rings * segments))[::-1]
    return V, quads + [bottom, top]


def test_quads_and_ngons(tmp_path):
    """Polygon files transfer like their fan triangulation, and stay polygons."""
    V, polygons = tube_polygons()
    P = bend(V, 0.8)
    markers = [(0, 0), (4, 4), (40, 40), (44, 44)]
    poly_dir, tri_dir = tmp_path / "poly", tmp_path / "tri"
    (Rp,), messages = transfer_files(poly_dir, source=(V, polygons), target=(V, polygons),
                                     markers=markers, poses=[P])
    assert not messages
    F = read_obj(poly_dir / "src.obj").F
    assert len(F) == 5 * 8 * 2 + 2 * 6  # quads -> 2 triangles, octagons -> 6
    (Rt,), _ = transfer_files(tri_dir, source=(V, F), target=(V, F), markers=markers, poses=[P])
    np.testing.assert_allclose(Rp, Rt, rtol=0, atol=1e-12)
    assert rel_error(Rp, P) < 1e-9  # to itself: the pose comes back
    out = (poly_dir / "out" / "pose0.obj").read_text().splitlines()
    faces = [ln for ln in out if ln.startswith("f ")]
    assert faces == [ln for ln in (poly_dir / "tgt.obj").read_text().splitlines()
                     if ln.startswith("f ")]
    assert {len(f.split()) - 1 for f in faces} == {4, 8}


def test_vt_vn_and_negative_indices(tmp_path):
    """``v/vt/vn`` corners and negative indices read (and transfer) like plain ones."""
    Vs, Fs = icosphere(2)
    Vt = Vs * [1.0, 1.6, 0.7]
    P = bend(Vs, 0.8)
    markers = [(i, i) for i in MARKERS]
    (plain,), _ = transfer_files(tmp_path / "plain", source=(Vs, Fs), target=(Vt, Fs),
                                 markers=markers, poses=[P])
    fancy_src = obj_text(Vs, Fs, vt=True, vn=True, negative=True)
    fancy_tgt = obj_text(Vt, Fs, vt=True, vn=True, negative=True)
    assert re.search(r"^f -\d+/-\d+/-\d+ -\d+/-\d+/-\d+ ", fancy_src, re.M)
    (fancy,), messages = transfer_files(tmp_path / "fancy", source=(Vs, Fs), target=(Vt, Fs),
                                        markers=markers, poses=[P], source_text=fancy_src,
                                        target_text=fancy_tgt)
    np.testing.assert_array_equal(fancy, plain)
    assert not messages
    out = (tmp_path / "fancy" / "out" / "pose0.obj").read_text().splitlines()
    kept = [ln for ln in fancy_tgt.splitlines() if ln.startswith(("vt ", "f ", "usemtl"))]
    assert [ln for ln in out if ln.startswith(("vt ", "f ", "usemtl"))] == kept
    # The normals are recomputed for the new shape: unit length, pointing outward.
    mesh = read_obj(tmp_path / "fancy" / "out" / "pose0.obj")
    N = np.array([[float(x) for x in ln.split()[1:]] for ln in out if ln.startswith("vn ")])
    assert len(N) == len(Vt)
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1, atol=1e-6)
    outward = mesh.V - mesh.V.mean(0)
    assert (np.einsum("ij,ij->i", N, outward) > 0).mean() > 0.9


def units_job(folder: Path, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """A sphere -> (finer, offset) ellipsoid job with every input scaled by ``scale``."""
    Vs, Fs = icosphere(2)
    Vt, Ft = icosphere(3)
    Vt = Vt * [1.0, 1.6, 0.7] + [3.0, -2.0, 1.0]
    poses = [bend(Vs, 0.5), bend(Vs, -0.9) + [0.5, 0.0, 0.0]]
    results, messages = transfer_files(
        folder, source=(Vs * scale, Fs), target=(Vt * scale, Ft),
        markers=[(i, i) for i in MARKERS], poses=[P * scale for P in poses],
    )
    assert not messages
    return results, load_correspondence(folder / "out" / "correspondence.npz").pairs


@pytest.mark.parametrize("scale", [1000.0, 0.001])
def test_units_do_not_matter(tmp_path, scale):
    """Scaling every input by 1000 or 1/1000 scales the result and changes nothing else."""
    base, base_pairs = units_job(tmp_path / "one", 1.0)
    scaled, pairs = units_job(tmp_path / "scaled", scale)
    np.testing.assert_array_equal(pairs, base_pairs)
    diag = bbox_diagonal(base[0])
    assert float(np.abs(scaled / scale - base).max()) < 1e-6 * diag
    # And through the written files (9 significant digits).
    for i in range(2):
        written = read_obj(tmp_path / "scaled" / "out" / f"pose{i}.obj").V
        assert float(np.abs(written / scale - base[i]).max()) < 1e-6 * diag


def test_pose_scale_mismatch_warns_and_auto_fixes(inputs, tmp_path, capsys):
    """Poses exported at 1/10 the reference's size: a warning naming --pose-scale, and
    ``--pose-scale auto`` gives results of the right size (a given factor: test_poses)."""
    Vs, Fs = icosphere(2)
    small = [write_obj_text(tmp_path / f"s{i}.obj", bend(Vs, 0.4 * i) / 10, Fs) for i in (1, 2)]
    corr = inputs / "corr" / "correspondence.npz"
    base = ["transfer", "--correspondence", corr, "--no-html", "-q"]

    code, _, err = run_cli([*base, "--poses", inputs / "p1.obj", inputs / "p2.obj", "--out",
                            tmp_path / "ref"], capsys)
    assert code == 0 and err == ""
    ref = [read_obj(tmp_path / "ref" / f"p{i}.obj").V for i in (1, 2)]
    diag = bbox_diagonal(ref[0])

    code, _, err = run_cli([*base, "--poses", *small, "--out", tmp_path / "warned"], capsys)
    assert code == 0
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("deftransfer: warning: "), err
    assert "--pose-scale" in lines[0] and "about 0.1 times the size" in lines[0]
    shrunk = read_obj(tmp_path / "warned" / "s1.obj").V
    assert 0.08 < bbox_diagonal(shrunk) / diag < 0.12  # without the fix: a tiny target

    code, _, err = run_cli([*base, "--poses", *small, "--out", tmp_path / "auto",
                            "--pose-scale", "auto"], capsys)
    assert code == 0 and err == ""
    for i in (1, 2):
        fixed = read_obj(tmp_path / "auto" / f"s{i}.obj").V
        assert abs(bbox_diagonal(fixed) / bbox_diagonal(ref[i - 1]) - 1) < 0.05
        assert rel_error(fixed, ref[i - 1]) < 0.05


def test_outputs_are_deterministic(inputs, tmp_path, capsys):
    """Same inputs, byte-identical OBJ and npz: twice in this process and once in another
    (another hash seed)."""
    def job(out: Path) -> list:
        return ["run", inputs / "job.yml", "--out", out, "--no-html", "-q"]

    for name in ("a", "b"):
        assert run_cli(job(tmp_path / name), capsys)[0] == 0
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    subprocess.run([sys.executable, "-m", "deftransfer", *map(str, job(tmp_path / "c"))],
                   check=True, env=env, cwd=ROOT, capture_output=True)
    runs = [snapshot(tmp_path / name) for name in ("a", "b", "c")]
    assert sorted(runs[0]) == ["correspondence.npz", "p1.obj", "p2.obj"]
    assert runs[0] == runs[1] == runs[2]


# --------------------------------------------------------------------------------------
# Hostile names: pose names become safe, unique page names; printed names are escaped

HOSTILE_NAMES = [
    "javascript:alert(1)", "JavaScript:alert(2)", "data:text,x", "a#b?c%41", "%2e%2e",
    "index", "index-pose", "Index", "INDEX-POSE-pose", "correspondence", "animation",
    "reference", "plotly.min", ".hidden", "..", "a b", "<img src=x onerror=alert(3)>",
    "x\" onclick=\"alert(4)", "tab\there", "esc\x1b[31m", "ünï", "snow☃",
    "javascript~3aalert~281~29", "~", "x" * 240,
]
SAFE_PAGE = re.compile(r"[A-Za-z0-9_~-][A-Za-z0-9._~-]*\.html")


def test_page_names_are_safe_unique_and_not_site_pages():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from deftransfer.web import SITE_PAGES, page_name

    pages = [page_name(n) for n in HOSTILE_NAMES]
    assert all(SAFE_PAGE.fullmatch(p) and len(p) <= 125 for p in pages), pages
    assert len(set(pages)) == len(pages)
    assert not {p.lower() for p in pages} & {f"{s}.html" for s in SITE_PAGES}
    assert page_name("horse-01") == "horse-01.html" and page_name("a.b_c") == "a.b_c.html"

    @settings(max_examples=150, derandomize=True, deadline=None)
    @given(st.lists(st.text(min_size=1, max_size=40), min_size=2, max_size=8, unique=True))
    def distinct(names):
        got = [page_name(n) for n in names]
        assert len(set(got)) == len(got) and all(SAFE_PAGE.fullmatch(p) for p in got)

    distinct()


def test_index_page_refuses_links_that_are_not_relative_files():
    from deftransfer.web import index_html

    for href in ("javascript:alert(1)", "https://example.com/", "/etc/passwd", "a#b", "a?b",
                 "a%41.html", "../up.html", "C:\\x.html", "a\nb.html"):
        with pytest.raises(ValueError, match="is not a relative file path"):
            index_html(title="t", links=[("x", href)])


@pytest.fixture(scope="module")
def hostile_site(inputs, tmp_path_factory) -> dict:
    """A results folder from poses with hostile names (and an earlier pose in it)."""
    poses = tmp_path_factory.mktemp("hostile-poses")
    out = tmp_path_factory.mktemp("hostile-site")
    run_correspond(inputs / "src.obj", inputs / "tgt.obj", inputs / "m.yml", out_dir=out)
    run_transfer([inputs / "p1.obj"], out_dir=out)
    names = [n for n in HOSTILE_NAMES if n not in ("..", "x" * 240)]
    paths = [shutil.copy(inputs / "p2.obj", poses / f"{n}.obj") for n in names]
    run_transfer(paths, out_dir=out)
    return {"dir": out, "names": names}


def index_links(folder: Path) -> list[str]:
    import html

    page = (folder / "index.html").read_text()
    return [html.unescape(h) for h in re.findall(r'<a href="([^"]*)"', page)]


def test_hostile_pose_names_get_safe_pages_and_keep_the_site(hostile_site):
    out, names = hostile_site["dir"], hostile_site["names"]
    links = index_links(out)
    # every pose (and the earlier p1) has its own page; every link is a file in the folder
    assert len(links) == len(set(links)) == 3 + len(names) + 1, links
    assert all(SAFE_PAGE.fullmatch(h) and (out / h).is_file() for h in links), links
    assert "deftransfer results" in (out / "index.html").read_text()
    assert "correspondence" in (out / "correspondence.html").read_text()[:3000].lower()
    for n in names:
        assert (out / f"{n}.obj").is_file()  # results keep the pose's name


@pytest.mark.browser
def test_hostile_pose_names_in_chromium(hostile_site, chromium):
    """Click every link of index.html: no dialog opens, every link goes to its file (each
    navigation is stopped at its request, so the index stays open for the next click)."""
    from urllib.parse import unquote, urlparse

    from browser_util import OpenedPage

    out = hostile_site["dir"]
    dialogs: list[str] = []
    opened = OpenedPage(chromium, out / "index.html")
    page, index = opened.page, opened.page.url

    def stop_navigation(route) -> None:
        if route.request.is_navigation_request() and route.request.url != index:
            route.abort("aborted")  # (no error page: the index stays)
        else:
            route.continue_()

    def dismiss(dialog) -> None:
        dialogs.append(dialog.message)
        dialog.dismiss()

    page.on("dialog", dismiss)
    page.route("**/*", stop_navigation)
    try:
        hrefs = page.eval_on_selector_all("a", "els => els.map(e => e.href)")
        assert len(hrefs) == len(index_links(out)) > len(HOSTILE_NAMES) // 2
        for i in range(len(hrefs)):
            try:
                with page.expect_request(lambda r: r.is_navigation_request(),
                                         timeout=5000) as request:
                    page.locator("a").nth(i).click()
            except Exception as err:  # a script link opens a dialog instead of a page
                raise AssertionError(f"{hrefs[i]}: no page opened; dialogs {dialogs}") from err
            url = request.value.url
            assert url.startswith(out.resolve().as_uri() + "/"), url
            target = Path(unquote(urlparse(url).path))
            assert target.parent == out.resolve() and target.is_file(), url
            assert not urlparse(url).query and not urlparse(url).fragment, url
        assert page.url == index and opened.errors == []
    finally:
        page.unroute("**/*", stop_navigation)
        page.remove_listener("dialog", dismiss)
        opened.close()
    assert dialogs == []


def test_printed_names_escape_control_characters(inputs, tmp_path, capsys):
    bad = tmp_path / "pose\x1b[2J\u202e\x07.obj"
    code, stdout, err = run_cli(["transfer", "--poses", bad, "--correspondence",
                                 inputs / "corr" / "correspondence.npz", "--out", tmp_path / "o",
                                 "-q"], capsys)
    assert_one_line_error(code, stdout, err, r"pose\\x1b\[2J\\u202e\\x07\.obj: no such mesh file")
    assert not re.search("[\x00-\x1f\x7f\u202e]", err.rstrip("\n"))
    # an undecodable byte in a name prints as the byte, not as a crash
    raw = os.fsdecode(os.fsencode(str(tmp_path)) + b"/\xff\xfe.obj")
    code, stdout, err = run_cli(["correspond", raw, inputs / "tgt.obj", inputs / "m.yml",
                                 "--out", tmp_path / "o", "-q"], capsys)
    assert_one_line_error(code, stdout, err, r"\\xff\\xfe\.obj: no such mesh file")
    # the summary line of a good run, and warnings, are escaped too
    out = tmp_path / "out\x1b[0m"
    code, stdout, err = run_cli(["transfer", "--poses", inputs / "p1.obj", "--correspondence",
                                 inputs / "corr" / "correspondence.npz", "--out", out, "-q",
                                 "--pose-scale", "1"], capsys)
    assert code == 0 and "out\\x1b[0m" in stdout and "\x1b" not in stdout + err


# --------------------------------------------------------------------------------------
# Input limits: alias bombs, devices, FIFOs, sizes, huge polygons

LAUGHS = "".join(
    f"{k}: &{k} [{', '.join(['*' + p] * 9) if p else ', '.join(['0'] * 9)}]\n"
    for p, k in zip(["", *"abcdefgh"], "abcdefghi", strict=True)
)  # nine lines that stand for 9**9 values


def bomb_files(inputs: Path, tmp: Path) -> dict[str, list]:
    """The CLI runs that once expanded a "billion laughs" (markers, settings, w_closest,
    config paths and inline markers)."""
    put(tmp / "markers.yml", LAUGHS + "markers: *i\n")
    put(tmp / "settings.yml", LAUGHS + "settings: {w_closest: *i}\n")
    put(tmp / "paths.yml", LAUGHS + f"source: {{reference: {inputs / 'src.obj'}, poses: *i}}\n"
        f"target: {{reference: {inputs / 'tgt.obj'}}}\nmarkers: {inputs / 'm.yml'}\n")
    put(tmp / "inline.yml", LAUGHS + f"source: {{reference: {inputs / 'src.obj'}}}\n"
        f"target: {{reference: {inputs / 'tgt.obj'}}}\nmarkers: *i\n")
    src, tgt = inputs / "src.obj", inputs / "tgt.obj"
    return {"markers": ["correspond", src, tgt, tmp / "markers.yml"],
            "settings": ["correspond", src, tgt, inputs / "m.yml", "--settings",
                         tmp / "settings.yml"],
            "config paths": ["run", tmp / "paths.yml"],
            "config markers": ["run", tmp / "inline.yml"]}


def test_yaml_alias_bombs_fail_fast_in_little_memory(inputs, tmp_path):
    """Each bomb: one short error line; the whole child stays under 500 MiB."""
    runs = bomb_files(inputs, tmp_path)
    code = (
        "import json, resource, sys, contextlib, io\n"
        "from deftransfer.cli import main\n"
        "out = []\n"
        "for argv in json.loads(sys.argv[1]):\n"
        "    err = io.StringIO()\n"
        "    with contextlib.redirect_stderr(err):\n"
        "        out.append([main(argv + ['--out', sys.argv[2], '-q']), err.getvalue()])\n"
        "print(json.dumps([out, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss]))\n"
    )
    argv = json.dumps([[str(a) for a in run] for run in runs.values()])
    # Through a small parent: Linux keeps ru_maxrss across exec, so a child forked
    # straight from pytest (hundreds of MiB by now) would report pytest's size.
    parent = ("import resource, subprocess, sys\n"
              "done = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
              "print(done.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
              "print(done.stdout, done.stderr, end='')\n")
    done = subprocess.run([sys.executable, "-c", parent, sys.executable, "-c", code, argv,
                           str(tmp_path / "o")], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    status, peak_kib = map(int, done.stdout.splitlines()[0].split())
    assert status == 0, done.stdout
    results, _ = json.loads(done.stdout.splitlines()[1])
    for what, (status, err) in zip(runs, results, strict=True):
        assert status == 2 and err.count("\n") == 1 and len(err) < 400, (what, err[:500])
        assert re.search(r"\.yml: the YAML stands for more than 1,000,000 values once its "
                         r"aliases \(\*name\) are expanded \(line \d+\)", err), (what, err)
    assert peak_kib / 1024 < 500, f"peak {peak_kib / 1024:.0f} MiB"  # 64 MiB here
    assert not (tmp_path / "o").exists()


def test_yaml_aliases_of_a_normal_size_are_accepted(tmp_path):
    """PyYAML writes aliases for shared objects; a few are fine."""
    from deftransfer.io import read_markers

    path = put(tmp_path / "m.yml", "pair: &p [1, 2]\nmarkers: [*p, [3, 4], {5: 6}]\n")
    assert read_markers(path).tolist() == [[1, 2], [3, 4], [5, 6]]


@pytest.mark.parametrize("kind", ["character device", "FIFO"])
@pytest.mark.parametrize("role", ["pose", "source", "markers", "config", "settings"])
def test_only_regular_files_are_read(inputs, tmp_path, capsys, kind, role):
    """/dev/zero once read forever and a FIFO hung: both are refused at once."""
    if kind == "FIFO":
        special = tmp_path / "pipe.obj"
        os.mkfifo(special)
        # If a regression blocks on the FIFO, open it for writing so the test fails
        # instead of hanging.
        def unblock():
            time.sleep(20)
            with contextlib.suppress(OSError):
                os.close(os.open(special, os.O_WRONLY | os.O_NONBLOCK))
        threading.Thread(target=unblock, daemon=True).start()
        match = r"pipe\.obj: is a FIFO \(named pipe\), not a \w+ file; deftransfer reads only"
    else:
        special = Path("/dev/zero")
        match = r"/dev/zero: is a character device, not a \w+ file; deftransfer reads only"
    corr = inputs / "corr" / "correspondence.npz"
    argv = {
        "pose": ["transfer", "--poses", special, "--correspondence", corr],
        "source": ["correspond", special, inputs / "tgt.obj", inputs / "m.yml"],
        "markers": ["correspond", inputs / "src.obj", inputs / "tgt.obj", special],
        "config": ["run", special],
        "settings": ["correspond", inputs / "src.obj", inputs / "tgt.obj", inputs / "m.yml",
                     "--settings", special],
    }[role]
    t0 = time.perf_counter()
    code, stdout, err = run_cli([*argv, "--out", tmp_path / "o", "-q"], capsys)
    assert_one_line_error(code, stdout, err, match)
    assert time.perf_counter() - t0 < 15


def test_input_size_limit(inputs, tmp_path, capsys, monkeypatch):
    big = put(tmp_path / "m.txt", "".join(f"{i} {i}\n" for i in range(300)))  # 2.7 KiB
    monkeypatch.setenv("DEFTRANSFER_MAX_INPUT_MB", "0.001")
    code, stdout, err = run_cli(["correspond", inputs / "src.obj", inputs / "src.obj", big,
                                 "--out", tmp_path / "o", "-q"], capsys)
    assert_one_line_error(code, stdout, err, r"src\.obj: is 0\.0 MiB, more than the 0\.0 MiB "
                          r"deftransfer reads from a mesh file; if it is right, set "
                          r"DEFTRANSFER_MAX_INPUT_MB to a larger size in MiB")
    from deftransfer.io.files import MAX_INPUT_BYTES, input_limit

    monkeypatch.delenv("DEFTRANSFER_MAX_INPUT_MB")
    assert input_limit("mesh") == MAX_INPUT_BYTES["mesh"] == 1 << 30
    assert input_limit("marker") == 1 << 20


def test_quoted_input_is_cut_in_messages(tmp_path):
    line = "v 1 2 " + "x" * 100_000
    with pytest.raises(MeshError) as caught:
        read_obj(put(tmp_path / "m.obj", f"v 0 0 0\n{line}\nv 0 1 0\nf 1 2 3\n"))
    message = str(caught.value)
    assert len(message) < 300 and "(100006 characters)" in message, message


def fan_obj(path: Path, corners: int, *, cycle: int | None) -> Path:
    """One polygon of ``corners`` corners: a disk (distinct vertices), or cycling over
    the first ``cycle`` vertices of a sphere written before it."""
    if cycle is None:
        t = np.linspace(0, 2 * np.pi, corners, endpoint=False)
        V, idx = np.stack([np.cos(t), np.sin(t), 0 * t], 1), np.arange(corners)
        head = "".join(f"v {x:.9f} {y:.9f} {z:.1f}\n" for x, y, z in V.tolist())
    else:
        V, F = icosphere(2)
        head = "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in V.tolist())
        head += "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)
        idx = F[0][np.arange(corners) % cycle]
    path.write_text(head + "f " + " ".join(str(i + 1) for i in idx) + "\n")
    return path


@pytest.mark.parametrize("cycle", [None, 3], ids=["disk", "repeated-vertices"])
def test_a_100000_corner_face_is_linear(tmp_path, cycle):
    import tracemalloc

    from deftransfer.geometry import MAX_EDGE_FAN, triangle_adjacency

    path = fan_obj(tmp_path / "fan.obj", 100_000, cycle=cycle)
    tracemalloc.start()
    try:
        mesh = read_obj(path)
        pairs = triangle_adjacency(mesh.F)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert mesh.polygon_sizes.max() == 100_000
    m = len(mesh.F)
    assert len(pairs) <= MAX_EDGE_FAN * (MAX_EDGE_FAN - 1) // 2 * 3 * m
    assert peak < 200 * 2**20, f"{peak / 2**20:.0f} MiB"


def test_a_100000_corner_face_transfers(inputs, tmp_path, capsys):
    """The fan over repeated vertices in the source: correspond and transfer work."""
    src = fan_obj(tmp_path / "src.obj", 100_000, cycle=3)
    out = tmp_path / "o"
    assert run_cli(["correspond", src, inputs / "tgt.obj", inputs / "m.yml", "--out", out,
                    "--no-html", "-q"], capsys)[0] == 0
    code, _, err = run_cli(["transfer", "--poses", src, "--out", out, "--no-html", "-q"], capsys)
    assert code == 0, err
    assert np.isfinite(read_obj(out / "src.obj").V).all()


# --------------------------------------------------------------------------------------
# Never destroy a user's file: outputs that are inputs, files of others


@pytest.fixture
def spread(tmp_path) -> dict[str, Path]:
    """A job whose inputs sit in separate folders, and a pose named like the target."""
    Vs, Fs = icosphere(2)
    folders = {k: tmp_path / k for k in ("src", "tgt", "poses", "mk", "cfg")}
    for f in folders.values():
        f.mkdir()
    write_obj_text(folders["src"] / "src.obj", Vs, Fs)
    write_obj_text(folders["tgt"] / "tgt.obj", Vs * [1.0, 1.6, 0.7], Fs)
    for name, amount in (("p1", 0.4), ("tgt", 0.8)):
        write_obj_text(folders["poses"] / f"{name}.obj", bend(Vs, amount), Fs)
    (folders["mk"] / "m.yml").write_text("markers: [" + ", ".join(f'"{i}:{i}"' for i in MARKERS)
                                         + "]\n")
    (folders["cfg"] / "job.yml").write_text(
        "source:\n  reference: ../src/src.obj\n  poses: [../poses/p1.obj, ../poses/tgt.obj]\n"
        "target:\n  reference: ../tgt/tgt.obj\nmarkers: ../mk/m.yml\n")
    return folders


@pytest.mark.parametrize("command", ["run", "correspond+transfer"])
@pytest.mark.parametrize("folder", ["src", "tgt", "poses", "mk", "cfg"])
def test_out_in_an_input_folder_never_replaces_an_input(spread, capsys, command, folder):
    before = {role: snapshot(f) for role, f in spread.items()}
    out = spread[folder]
    poses = [spread["poses"] / "p1.obj", spread["poses"] / "tgt.obj"]
    if command == "run":
        runs = [["run", spread["cfg"] / "job.yml"]]
    else:
        runs = [["correspond", spread["src"] / "src.obj", spread["tgt"] / "tgt.obj",
                 spread["mk"] / "m.yml"], ["transfer", "--poses", *poses]]
    for argv in runs:
        code, stdout, err = run_cli([*argv, "--out", out, "-q"], capsys)
        if code:
            break
    for role, files in before.items():  # no input changed, whatever happened
        now = snapshot(spread[role])
        assert {k: now[k] for k in files} == files, role
    clash = {"poses": "poses/p1.obj: is the input pose .*poses/p1.obj",
             "tgt": "tgt/tgt.obj: is the input target mesh .*tgt/tgt.obj"}.get(folder)
    if clash:
        assert_one_line_error(code, stdout, err, clash + "; writing the result there would "
                              "replace it: choose another output folder with --out")
        assert not (out / "index.html").exists()  # refused before anything was written
    else:
        assert code == 0, err
        assert (out / "p1.obj").is_file() and (out / "index.html").is_file()


def test_a_hard_link_to_an_input_is_refused(inputs, tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    os.link(inputs / "p1.obj", out / "walk.obj")
    pose = shutil.copy(inputs / "p2.obj", tmp_path / "walk.obj")
    before = (inputs / "p1.obj").read_bytes()
    code, stdout, err = run_cli(["transfer", "--poses", pose, "--correspondence",
                                 inputs / "corr" / "correspondence.npz", "--out", out, "-q"],
                                capsys)
    # out/walk.obj is a hard link to p1.obj: while p1.obj is no input of the run, it is
    # just a file the user put there; once p1.obj is an input, it is that input.
    assert_one_line_error(code, stdout, err, r"o/walk\.obj: exists and is not a result of "
                          r"deftransfer for this target")
    code, stdout, err = run_cli(["transfer", "--poses", pose, inputs / "p1.obj",
                                 "--correspondence", inputs / "corr" / "correspondence.npz",
                                 "--out", out, "-q"], capsys)
    assert_one_line_error(code, stdout, err, r"o/walk\.obj: is the input pose .*inputs\d*/"
                          r"p1\.obj \(the same file\)")
    assert (inputs / "p1.obj").read_bytes() == before


@pytest.mark.parametrize("name", ["index.html", "p1.obj", "plotly.min.js", "reference.html"])
def test_files_not_written_by_deftransfer_are_not_replaced(inputs, tmp_path, capsys, name):
    out = tmp_path / "o"
    out.mkdir()
    (out / name).write_text("the user's own file\n")
    code, stdout, err = run_cli(["transfer", "--poses", inputs / "p1.obj", "--correspondence",
                                 inputs / "corr" / "correspondence.npz", "--out", out, "-q"],
                                capsys)
    assert_one_line_error(code, stdout, err, rf"o/{re.escape(name)}: exists and is not a result "
                          r"of deftransfer for this target; move it away or choose another "
                          r"output folder with --out")
    assert sorted(os.listdir(out)) == [name]
    assert (out / name).read_text() == "the user's own file\n"


def test_results_for_another_target_are_not_replaced(inputs, earlier, tmp_path, capsys):
    kept = tmp_path / "kept"
    shutil.copytree(earlier, kept)
    before = snapshot(kept)
    other = shutil.copy(inputs / "tgt.obj", tmp_path / "other-target.obj")
    # correspond: the folder's correspondence is for tgt.obj
    code, stdout, err = run_cli(["correspond", inputs / "src.obj", other, inputs / "m.yml",
                                 "--out", kept, "-q"], capsys)
    assert_one_line_error(code, stdout, err, r"kept/correspondence\.npz: exists and is not a "
                          r"result of deftransfer for this target")
    # transfer with another target's correspondence: p1.obj there is a result for tgt.obj
    run_correspond(inputs / "src.obj", other, inputs / "m.yml", out_dir=tmp_path / "c2",
                   html=False)
    code, stdout, err = run_cli(["transfer", "--poses", inputs / "p1.obj", "--correspondence",
                                 tmp_path / "c2" / "correspondence.npz", "--out", kept, "-q"],
                                capsys)
    assert_one_line_error(code, stdout, err, r"kept/p1\.obj: exists and is not a result of "
                          r"deftransfer for this target")
    assert snapshot(kept) == before
    # the same target again: results are replaced
    assert run_cli(["transfer", "--poses", inputs / "p1.obj", "--out", kept, "-q"],
                   capsys)[0] == 0


def test_result_header_names_the_target_and_escapes_names(inputs, tmp_path):
    pose = shutil.copy(inputs / "p1.obj", tmp_path / "x\nv 9 9 9.obj")
    run_transfer([pose], out_dir=tmp_path / "o",
                 correspondence=inputs / "corr" / "correspondence.npz",
                 output=OutputOptions(html=False))
    from deftransfer.io import result_target

    result = tmp_path / "o" / "x\nv 9 9 9.obj"
    head = result.read_text().splitlines()[:4]
    assert head[0].endswith("in the pose of x\\nv 9 9 9.obj"), head  # still one comment
    assert result_target(result) == str(inputs / "tgt.obj")
    assert len(read_obj(result).V) == 162  # no vertex smuggled in through the name


def test_one_file_results_are_replaced_by_a_rerun_but_not_a_users_file(inputs, tmp_path):
    """glb, PC2, MDD and npz results are recognised by their own readers as poses of
    the target (a PC2 header says nothing about its maker)."""
    out = tmp_path / "o"
    corr = inputs / "corr" / "correspondence.npz"
    formats = "obj,glb,pc2,mdd,npz"
    run_transfer([inputs / "p1.obj", inputs / "p2.obj"], out_dir=out, correspondence=corr,
                 output=OutputOptions(formats=formats, html=False))
    names = sorted(p.name for p in out.iterdir())
    assert {"tgt.glb", "tgt.pc2", "tgt.mdd", "tgt.npz"} <= set(names)
    run_transfer([inputs / "p2.obj", inputs / "p1.obj"], out_dir=out, correspondence=corr,
                 output=OutputOptions(formats=formats, html=False))  # a rerun replaces them
    assert sorted(p.name for p in out.iterdir()) == names
    (out / "tgt.pc2").write_bytes(b"someone else's point cache")
    with pytest.raises(OutputError, match=r"o/tgt\.pc2: exists and is not a result of "
                       r"deftransfer for this target"):
        run_transfer([inputs / "p1.obj"], out_dir=out, correspondence=corr,
                     output=OutputOptions(formats="pc2", html=False))
    assert (out / "tgt.pc2").read_bytes() == b"someone else's point cache"

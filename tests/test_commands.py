"""The commands on files (deftransfer.commands): bad output folders fail cleanly and
leave earlier results whole, and the meshes people actually have work (that a user's
file is never replaced is test_output_replace_rules').

Odd but valid meshes (degenerate and sliver triangles, duplicated faces, non-manifold and
boundary edges, unreferenced vertices, several parts, polygons, ``v/vt/vn`` and negative
indices, any units) must transfer sensibly. Each reader's own table of bad inputs is
pinned once, through the library, in its module's test file; the CLI's one-line errors
are test_cli's.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import (
    MARKERS,
    ROOT,
    assert_one_line_error,
    bend,
    cylinder,
    icosphere,
    obj_text,
    random_rotation,
    rel_error,
    restore,
    run_cli,
    snapshot,
    split_face,
    transfer_files,
    write_obj_text,
)

from deftransfer.commands import run_transfer
from deftransfer.errors import OutputError
from deftransfer.geometry import bbox_diagonal
from deftransfer.io import load_correspondence, read_obj
from deftransfer.settings import OutputOptions
from deftransfer.similarity import rest_similarity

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
    one only, the other is placed by its matched triangles (markers on the main surface
    are enough: no warning).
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
        assert not messages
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

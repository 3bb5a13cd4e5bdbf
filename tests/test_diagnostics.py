"""The marker checks: each common mistake gets its named warning, good markers none."""

from __future__ import annotations

import importlib.util
import warnings
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import DATA, ROOT, icosphere, needs_data, random_rotation
from scipy.spatial import cKDTree

from deftransfer import diagnostics
from deftransfer.cli import main
from deftransfer.correspondence import correspond
from deftransfer.errors import DeftransferWarning, MarkerError
from deftransfer.geometry import surface_size
from deftransfer.io import read_markers, read_obj
from deftransfer.settings import FAR_P95_WARN, MIN_CHECKED_PAIRS, MIRROR_SIDE
from deftransfer.similarity import fit_similarity
from deftransfer.symmetry import mirror_symmetry


def kinds(findings) -> list[str]:
    return [f.kind for f in findings]


@pytest.fixture(scope="module")
def pair():
    """A lumpy source and a target that is the source moved, scaled and bent a little
    (so markers have a small, nonzero rest-pose residual), with 30 markers at random
    vertices. Each mesh's vertices are in its own random order, as two unrelated
    files' would be (otherwise shifted or swapped indices would pair the same points)."""
    rng = np.random.default_rng(5)
    V, F = icosphere(3)
    V = V * [1.0, 0.6, 1.8]
    R = random_rotation(rng)
    Vt = 2.5 * (V + 0.03 * np.sin(3 * V[:, [1, 2, 0]])) @ R.T + [4.0, -1.0, 2.0]
    idx = rng.choice(len(V), 30, replace=False)
    order_s, order_t = rng.permutation(len(V)), rng.permutation(len(V))
    new_s, new_t = np.argsort(order_s), np.argsort(order_t)  # old index -> new index
    M = np.stack([new_s[idx], new_t[idx]], axis=1)
    return V[order_s], new_s[F], Vt[order_t], new_t[F], M


def findings(pair, M, **kw):
    V, F, Vt, Ft = pair[:4]
    return diagnostics.marker_findings(V_source=V, F_source=F, V_target=Vt, F_target=Ft,
                                       markers=M, where="m.yml: markers", **kw)


def test_good_markers_give_no_warning(pair):
    assert findings(pair, pair[4]) == []


def test_one_based_indices_are_named(pair):
    (found,) = findings(pair, pair[4] + 1)
    assert found.kind == "one-based"
    assert found.message.startswith("m.yml: markers: the indices look 1-based")
    assert "subtract 1 from every index" in found.message


def test_a_marker_at_vertex_0_is_never_called_1_based(pair):
    M = pair[4].copy() + 1
    M[0] = [0, 0]
    assert "one-based" not in kinds(findings(pair, M))


def test_swapped_columns_are_named(pair):
    found = findings(pair, pair[4][:, ::-1])
    assert kinds(found) == ["swapped"]
    assert "columns look swapped" in found[0].message


def test_a_target_vertex_used_twice_is_named(pair):
    M = pair[4].copy()
    M[7, 1] = M[2, 1]
    found = findings(pair, M)
    assert "duplicate-target" in kinds(found)
    msg = next(f.message for f in found if f.kind == "duplicate-target")
    assert f"target vertex {M[2, 1]} is the partner of 2 source vertices" in msg
    assert "markers[2]" in msg and "markers[7]" in msg


def test_an_outlier_pair_is_named_with_its_residual(pair):
    V, F, Vt, Ft, M = pair
    M = M.copy()
    far = np.argmax(np.linalg.norm(Vt - Vt[M[4, 1]], axis=1))
    M[4, 1] = far
    found = findings(pair, M)
    assert kinds(found) == ["outlier"]
    assert f"markers[4] {M[4, 0]}:{far}" in found[0].message
    assert "1 marker pair does not fit the others" in found[0].message
    assert found[0].message.endswith("check it with deftransfer markers SOURCE TARGET "
                                     "--markers FILE")


def test_the_messages_suggest_the_callers_review_command(pair):
    """``deftransfer arkit`` has no SOURCE to name: its messages give the template's."""
    V, F, Vt, Ft, M = pair
    M = M.copy()
    M[4, 1] = np.argmax(np.linalg.norm(Vt - Vt[M[4, 1]], axis=1))
    review = "deftransfer markers --template arkit TARGET --markers FILE"
    assert findings(pair, M, review=review)[0].message.endswith(f"with {review}")
    few = findings(pair, M[:MIN_CHECKED_PAIRS - 1] + 1, review=review)
    assert few[0].kind == "unchecked" and few[0].message.endswith(f"with {review}")


def test_too_few_markers_on_a_part(pair):
    V, F, Vt, Ft, M = pair
    # A second part (an ear) with 2 markers, and a mesh whose markers all sit at one end.
    ear = V * 0.3 + [0, 2, 0]
    V2, F2 = np.vstack([V, ear]), np.vstack([F, F + len(V)])
    on_target = fit_similarity(V[M[:, 0]], Vt[M[:, 1]]).apply(ear)  # where the fit puts it
    Vt2, Ft2 = np.vstack([Vt, on_target]), np.vstack([Ft, F + len(V)])
    M2 = np.vstack([M, [[len(V), len(V)], [len(V) + 5, len(V) + 5]]])
    found = diagnostics.marker_findings(V_source=V2, F_source=F2, V_target=Vt2, F_target=Ft2,
                                        markers=M2)
    assert kinds(found) == ["few-markers"]
    assert f"part of {len(V)} vertices around vertex {len(V)} has only 2 markers" in \
        found[0].message
    end = M[np.argsort(V[M[:, 0], 2])[:8]]
    assert "few-markers" not in kinds(findings(pair, end))  # enough to fit: asked after a poor fit
    found = diagnostics.coverage_findings(V_source=V, F_source=F, markers=end, where="m")
    assert kinds(found) == ["few-markers"] and "too few markers (8)" in found[0].message
    assert diagnostics.coverage_findings(V_source=V, F_source=F, markers=M) == []


@pytest.mark.parametrize("k", [3, 5, MIN_CHECKED_PAIRS - 1])
def test_a_small_good_file_gets_a_too_few_pairs_note_and_no_warning(pair, k):
    M = pair[4][:k]
    assert M.min() >= 1  # so it could be 1-based
    (found,) = findings(pair, M)
    assert found.kind == "unchecked" and found.note
    assert found.message.startswith(
        f"m.yml: markers: too few pairs to check whether the indices are 1-based or the "
        f"columns swapped ({k}; the comparison needs {MIN_CHECKED_PAIRS} or more)")


@pytest.mark.parametrize("mistake", ["one-based", "swapped"])
def test_a_mistake_is_caught_from_the_required_count_of_pairs(pair, mistake):
    M = pair[4] + 1 if mistake == "one-based" else pair[4][:, ::-1]
    assert kinds(findings(pair, M[:MIN_CHECKED_PAIRS - 1])) == ["unchecked"]
    for k in (MIN_CHECKED_PAIRS, 20):
        assert kinds(findings(pair, M[:k])) == [mistake], k


@pytest.fixture(scope="module")
def mirrored():
    """A lumpy source with one plane of mirror symmetry (x = 0: every bump is even in x),
    a target that is the source bent symmetrically, scaled, turned and moved, each in its
    own vertex order; 30 markers, the vertex mirroring each target vertex, and each
    marker's distance from the plane (a fraction of the size)."""
    rng = np.random.default_rng(8)
    V, F = icosphere(3)  # its vertices are symmetric in x = 0
    x, y, z = V.T
    V = np.stack([x * (1 + 0.2 * z), 0.6 * y + 0.3 * z**2, 1.8 * z + 0.2 * y], axis=1)
    x, y, z = V.T
    Vt = np.stack([1.2 * x, y + 0.1 * x**2, z - 0.05 * y**2], axis=1)
    Vt = 2.5 * Vt @ random_rotation(rng).T + [4.0, -1.0, 2.0]
    mirror = cKDTree(V).query(V * [-1, 1, 1])[1]  # x -> -x, exact
    order_s, order_t = rng.permutation(len(V)), rng.permutation(len(V))
    new_s, new_t = np.argsort(order_s), np.argsort(order_t)
    idx = rng.choice(len(V), 30, replace=False)
    M = np.stack([new_s[idx], new_t[idx]], axis=1)
    mirror_t = new_t[mirror[order_t]]  # in the target's order
    side = np.abs(V[idx, 0]) / surface_size(V, F)
    return V[order_s], new_s[F], Vt[order_t], new_t[F], M, mirror_t, side


def test_a_left_right_mix_up_is_named_with_its_mirror_vertex(mirrored):
    V, F, Vt, Ft, M, mirror_t, side = mirrored
    far = np.argsort(-side)[:2]  # the two pairs farthest from the plane
    W = M.copy()
    W[far, 1] = mirror_t[M[far, 1]]
    found = findings(mirrored, W)
    assert kinds(found) == ["left-right", "left-right"]
    for f, k in zip(found, np.sort(far), strict=True):
        assert f.message.startswith(
            f"m.yml: markers[{k}] {W[k, 0]}:{W[k, 1]}: the target is on the other side (left "
            f"and right mixed up?); its mirror vertex {M[k, 1]} fits")
    # The fit alone calls them outliers: named as the mix-up instead, not also.
    fit = diagnostics.marker_fit(V_source=V, V_target=Vt, markers=W,
                                 size=surface_size(Vt, Ft))
    assert set(fit.outliers) == set(far)


def test_a_good_file_on_a_symmetric_mesh_has_no_left_right_mix_up(mirrored):
    V, F, Vt, Ft, M, _, side = mirrored
    assert (side > 2 * MIRROR_SIDE).sum() >= 10  # most pairs clearly on one side
    fit = diagnostics.marker_fit(V_source=V, V_target=Vt, markers=M,
                                 size=surface_size(Vt, Ft))
    found = diagnostics.left_right_mixups(V_source=V, F_source=F, V_target=Vt, markers=M,
                                          fit=fit, symmetry_source=mirror_symmetry(V),
                                          symmetry_target=mirror_symmetry(Vt))
    assert len(found.pairs) == 0
    assert findings(mirrored, M) == []


def test_only_a_mix_up_clearly_off_the_plane_is_named(mirrored):
    V, F, Vt, Ft, M, mirror_t, side = mirrored
    (near,) = np.flatnonzero((side < MIRROR_SIDE) & (mirror_t[M[:, 1]] != M[:, 1]))[:1]
    far = np.argmax(side)
    W = M.copy()
    W[[near, far], 1] = mirror_t[M[[near, far], 1]]
    named = [f.message for f in findings(mirrored, W) if f.kind == "left-right"]
    assert len(named) == 1 and named[0].startswith(f"m.yml: markers[{far}] ")


def test_out_of_range_markers_say_what_they_look_like():
    hint = diagnostics.out_of_range_hint
    assert "swapped" in hint(np.array([[900, 3]]), n_source=500, n_target=1000)
    assert "1-based" in hint(np.array([[500, 3], [1, 1000]]), n_source=500, n_target=1000)
    assert hint(np.array([[0, 3], [5000, 1]]), n_source=500, n_target=1000) == ""


def test_surface_distances_are_exact_near_the_surface():
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]])
    F = np.array([[0, 1, 2], [0, 2, 3]])
    P = np.array([[0.5, 0.5, 0.2], [2, 0.5, 0], [0.2, 0.7, -0.3]])
    np.testing.assert_allclose(diagnostics.surface_distances(P, V, F), [0.2, 1.0, 0.3])


def test_fit_findings_name_unmatched_triangles_and_a_far_fit(sphere):
    V, F = sphere
    pairs = np.stack([np.arange(len(F))] * 2, axis=1)
    good = diagnostics.fit_findings(V_source_deformed=V, F_source=F, V_target=V, F_target=F,
                                    pairs=pairs, where="t.obj")
    assert good.findings == [] and good.unmatched == 0
    assert good.source_mean < 1e-12 and np.abs(good.target_distance).max() < 1e-12
    bad = diagnostics.fit_findings(V_source_deformed=V * 1.1, F_source=F, V_target=V,
                                   F_target=F, pairs=pairs[: len(F) // 2], where="t.obj")
    assert kinds(bad.findings) == ["unmatched", "far"]
    assert bad.unmatched == len(F) - len(F) // 2
    assert f"t.obj: {bad.unmatched} of {len(F)} target triangles" in bad.findings[0].message
    assert "mean" in bad.findings[1].message and "95th percentile" in bad.findings[1].message
    # Target vertices are 0.1 from the scaled sphere (radius 1): 0.1 / size of the target.
    size = surface_size(V, F)
    assert np.abs(bad.target_distance - 0.1 / size).max() < 0.01 / size


# --------------------------------------------------------------------------------------
# The command line


def test_correspond_warns_and_strict_refuses(tmp_path, capsys, pair):
    from helpers import write_obj_text

    V, F, Vt, Ft, M = pair
    src = write_obj_text(tmp_path / "s.obj", V, F)
    tgt = write_obj_text(tmp_path / "t.obj", Vt, Ft)
    one = tmp_path / "one.txt"
    one.write_text("".join(f"{s + 1} {t + 1}\n" for s, t in M))
    assert main(["correspond", str(src), str(tgt), str(one), "--out", str(tmp_path / "a"),
                 "-q", "--no-html"]) == 0
    err = capsys.readouterr().err
    assert "deftransfer: warning: " + str(one) + ": markers: the indices look 1-based" in err
    assert len([line for line in err.splitlines() if "look 1-based" in line]) == 1
    assert (tmp_path / "a" / "correspondence.npz").is_file()
    assert main(["correspond", str(src), str(tgt), str(one), "--out", str(tmp_path / "b"),
                 "-q", "--strict"]) == 2
    err = capsys.readouterr().err
    assert "look 1-based" in err
    assert err.strip().splitlines()[-1].startswith(
        f"deftransfer: error: {one}: markers: 1 marker warning (one-based) and --strict")
    assert not (tmp_path / "b").exists()


def test_strict_lets_a_small_good_file_pass_with_a_note(tmp_path, capsys, pair):
    from helpers import write_obj_text

    V, F, Vt, Ft, M = pair
    src = write_obj_text(tmp_path / "s.obj", V, F)
    tgt = write_obj_text(tmp_path / "t.obj", Vt, Ft)
    small = tmp_path / "small.txt"
    small.write_text("".join(f"{s} {t}\n" for s, t in M[:5]))
    assert main(["correspond", str(src), str(tgt), str(small), "--out", str(tmp_path / "a"),
                 "-q", "--no-html", "--strict"]) == 0
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"deftransfer: note: {small}: markers: too few pairs to check")
    assert (tmp_path / "a" / "correspondence.npz").is_file()


# --------------------------------------------------------------------------------------
# The reference data: every mistake on every pair


def _mistakes():
    spec = importlib.util.spec_from_file_location("marker_mistakes",
                                                  ROOT / "scripts" / "marker_mistakes.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


PAIRS = {
    "cat-dog": ("lowpoly/cat/cat_reference.obj", "lowpoly/dog/dog_reference.obj",
                "lowpoly/markers-cat-dog.yml"),
    "cat-lion": ("sumner/cat-poses/cat-reference.obj", "sumner/lion-poses/lion-reference.obj",
                 "sumner/markers-cat-lion.yml"),
    "horse-camel": ("sumner/horse-poses/horse-reference.obj",
                    "sumner/camel-poses/camel-reference.obj", "sumner/markers-horse-camel.yml"),
}


#: Every marker file: the pairs above, the other files of the same meshes, and the demo's.
FILES = {
    **PAIRS,
    "cat-dog (txt)": (*PAIRS["cat-dog"][:2], "lowpoly/markers.txt"),
    "horse-camel (cons)": (*PAIRS["horse-camel"][:2], "sumner/horse-camel.cons"),
    "demo": tuple(str(ROOT / "deftransfer" / "demo" / f)
                  for f in ("source.obj", "target.obj", "markers.yml")),
}


@pytest.fixture(scope="module")
def marker_file():
    """``get(name)``: the source and target meshes and the markers of one of FILES, and
    both meshes' planes of mirror symmetry (``planes``, found by ``mirror_symmetry``);
    skipped when the data is absent. The files share meshes: each is read, and its plane
    found, once for the module."""
    meshes, planes = {}, {}

    def mesh(path):
        if path not in meshes:
            meshes[path] = read_obj(path)
        return meshes[path]

    def plane(path):
        if path not in planes:
            planes[path] = mirror_symmetry(mesh(path).V)
        return planes[path]

    def get(name):
        paths = [DATA / f for f in FILES[name]]  # the demo's are absolute
        if not all(p.exists() for p in paths):
            pytest.skip(f"reference data not found: {paths[0]}")
        return SimpleNamespace(src=mesh(paths[0]), tgt=mesh(paths[1]),
                               M=read_markers(paths[2]), planes=(plane(paths[0]),
                                                                 plane(paths[1])))

    return get


@pytest.mark.data
@pytest.mark.parametrize("name", list(PAIRS))
def test_each_mistake_on_the_data_gets_its_named_warning(marker_file, name):
    case = marker_file(name)
    src, tgt = case.src, case.tgt
    made = _mistakes().mistakes(case.M, len(src.V), len(tgt.V))
    assert set(made) == {"good", "one-based", "swapped", "duplicate-target", "outlier",
                         "few-markers"}, made.keys()
    planes = diagnostics.marker_symmetries(src.V, tgt.V)  # what each call finds: found once
    for mistake, M in made.items():
        found = kinds(f for f in diagnostics.marker_findings(
            V_source=src.V, F_source=src.F, V_target=tgt.V, F_target=tgt.F, markers=M,
            symmetries=planes)
            if not f.note)  # the 6 few-markers pairs are too few to compare readings
        if mistake == "few-markers":  # named after a poor fit, which the next test checks
            found += kinds(diagnostics.coverage_findings(V_source=src.V, F_source=src.F,
                                                         markers=M))
        if mistake == "good":
            assert found == [], name
        else:
            assert found[0] == mistake, (name, mistake, found)


@pytest.mark.data
@pytest.mark.parametrize("name", ["cat-dog", "cat-lion"])
def test_good_markers_on_the_data_give_no_warning_after_correspond(marker_file, name, request):
    case = marker_file(name)
    src, tgt = case.src, case.tgt
    if name == "cat-lion":  # the default run's correspondence, made once (conftest)
        corr = request.getfixturevalue("cat_lion_run").stored
    else:
        corr = correspond(V_source=src.V, F_source=src.F, V_target=tgt.V, F_target=tgt.F,
                          markers=case.M)
    report = diagnostics.fit_findings(V_source_deformed=corr.V_source_deformed, F_source=src.F,
                                      V_target=tgt.V, F_target=tgt.F, pairs=corr.pairs)
    assert report.findings == []
    assert report.source_p95 < 0.5 * FAR_P95_WARN


@pytest.mark.data
@pytest.mark.parametrize("name", list(FILES))
def test_small_subsets_of_the_real_files_are_noted_never_called_1_based_or_swapped(marker_file,
                                                                                  name):
    case = marker_file(name)
    src, tgt, M = case.src, case.tgt, case.M
    planes = diagnostics.marker_symmetries(src.V, tgt.V)  # the meshes' own: found once
    rng = np.random.default_rng(11)
    noted = 0
    for k in range(3, MIN_CHECKED_PAIRS + 1):
        # Below the count no reading is compared (the note only, whatever the draw): one
        # draw per count shows it; at the count the comparison runs, on 20.
        # (scripts/marker_mistakes.py --subsets draws hundreds.)
        for _ in range(20 if k == MIN_CHECKED_PAIRS else 1):
            S = M[rng.choice(len(M), k, replace=False)]
            found = kinds(diagnostics.marker_findings(V_source=src.V, F_source=src.F,
                                                      V_target=tgt.V, F_target=tgt.F,
                                                      markers=S, symmetries=planes))
            assert not {"one-based", "swapped"} & set(found), (name, S.tolist(), found)
            if S.min() >= 1:  # could be 1-based: too few to say below the count
                assert ("unchecked" in found) == (k < MIN_CHECKED_PAIRS), (name, k)
                noted += k < MIN_CHECKED_PAIRS
    assert noted >= 5, noted  # the note was asked of most counts below the count


@pytest.mark.data
@pytest.mark.parametrize("name", list(FILES))
def test_the_real_files_have_no_left_right_mix_up_until_one_is_made(marker_file, name):
    case = marker_file(name)
    src, tgt, M = case.src, case.tgt, case.M

    def left_right(W, planes=None):
        return sorted(int(f.message.split("[", 1)[1].split("]", 1)[0])
                      for f in diagnostics.marker_findings(
                          V_source=src.V, F_source=src.F, V_target=tgt.V, F_target=tgt.F,
                          markers=W, symmetries=planes) if f.kind == "left-right")

    assert left_right(M) == []  # the planes found by the check itself
    planes = sym_s, sym_t = case.planes
    rng = np.random.default_rng(12)
    for k in (3, 5, 10, 20):  # (scripts/marker_mistakes.py --mirror N draws N of each)
        for _ in range(5):
            assert left_right(M[rng.choice(len(M), k, replace=False)], planes) == [], k
    # Three pairs far from the plane (4 % of the size) with their targets mirrored.
    side = np.minimum(
        np.abs((src.V[M[:, 0]] - sym_s.point) @ sym_s.normal) / surface_size(src.V, src.F),
        np.abs((tgt.V[M[:, 1]] - sym_t.point) @ sym_t.normal) / surface_size(tgt.V, tgt.F))
    for _ in range(5):
        far = rng.choice(np.flatnonzero(side > 0.04), 3, replace=False)
        W = M.copy()
        W[far, 1] = sym_t.mirror[M[far, 1]]
        assert left_right(W, planes) == sorted(far), far


@needs_data("lowpoly/cat/cat_reference.obj", "lowpoly/dog/dog_reference.obj",
            "lowpoly/markers-cat-dog.yml")
@pytest.mark.data
def test_one_based_cat_dog_warns_about_its_consequences_too(marker_file):
    case = marker_file("cat-dog")
    src, tgt, M = case.src, case.tgt, case.M + 1
    corr = correspond(V_source=src.V, F_source=src.F, V_target=tgt.V, F_target=tgt.F,
                      markers=M)
    report = diagnostics.fit_findings(V_source_deformed=corr.V_source_deformed, F_source=src.F,
                                      V_target=tgt.V, F_target=tgt.F, pairs=corr.pairs)
    assert kinds(report.findings) == ["unmatched", "far"]
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeftransferWarning)
        with pytest.raises(MarkerError):
            raise diagnostics.strict_error(report.findings, "m")

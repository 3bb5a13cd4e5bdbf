"""Meshes of many pieces (deftransfer.pieces, through correspond): a synthetic head."""

import json
import re
import sys
import time

import numpy as np
import pytest
from helpers import DATA, ROOT, icosphere, needs_data, random_rotation, run_cli

from deftransfer import Settings, correspond
from deftransfer.mesh import Parts

#: The synthetic head's pieces: name, radius, centre. A face sphere, an eyeball half in
#: its surface, three teeth in a row inside the mouth's end, a lash strip above the eye.
HEAD = (("face", 1.0, (0, 0, 0)), ("eye", 0.25, (0.55, 0.3, 0.8)),
        ("tooth", 0.1, (-0.2, -0.5, 0.7)), ("tooth", 0.1, (0.0, -0.55, 0.7)),
        ("tooth", 0.1, (0.2, -0.5, 0.7)))


def synthetic_head(pieces=HEAD, *, stretch=(1.0, 1.0, 1.0), subdivisions=(2, 1)):
    """Spheres, one per piece, as one mesh with a part name per triangle; the target
    kind is stretched (its pieces keep their shape and follow the stretch)."""
    Vs, Fs, names, of = [], [], [], []
    for k, (name, radius, centre) in enumerate(pieces):
        V, F = icosphere(subdivisions[0] if k == 0 else subdivisions[1], radius)
        Fs.append(F + sum(len(v) for v in Vs))
        Vs.append((V + centre) * stretch)
        if name not in names:
            names.append(name)
        of.append(np.full(len(F), names.index(name)))
    return np.vstack(Vs), np.vstack(Fs), Parts(tuple(names), np.concatenate(of))


def face_markers(V, n=10):
    """Markers on the face piece only (its first vertices: the icosahedron's corners)."""
    return np.stack([np.arange(n), np.arange(n)], axis=1)


def correspond_heads(Vs, Fs, ps, Vt, Ft, pt, markers, **settings):
    return correspond(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers,
                      parts_source=ps, parts_target=pt, settings=Settings(**settings))


@pytest.fixture(scope="module")
def heads():
    """A source head and a stretched, finer target with its pieces in reverse order."""
    Vs, Fs, ps = synthetic_head()
    Vt, Ft, pt = synthetic_head(HEAD[:1] + HEAD[:0:-1], stretch=(1.15, 0.9, 1.05),
                                subdivisions=(3, 2))
    return Vs, Fs, ps, Vt, Ft, pt


def triangle_pieces(corr, Fs, Ft):
    pm = corr.pieces
    return (pm.source_labels[Fs[corr.pairs[:, 0], 0]], pm.target_labels[Ft[corr.pairs[:, 1], 0]])


# The target's pieces in reverse: face 0, teeth 3 2 1 -> 1 2 3, eye 4 -> the last.
EXPECTED = {(0, 0), (1, 4), (2, 3), (3, 2), (4, 1)}


@pytest.mark.parametrize("named", [True, False], ids=["by-name", "by-place"])
def test_unmarked_pieces_are_carried_paired_and_matched_with_their_counterpart(heads, named):
    Vs, Fs, ps, Vt, Ft, pt = heads
    corr = correspond_heads(Vs, Fs, ps if named else None, Vt, Ft, pt if named else None,
                            face_markers(Vs))
    pm = corr.pieces
    assert {tuple(p) for p in pm.pairs.tolist()} == EXPECTED
    assert pm.how[0] == "markers" and pm.marked.tolist() == [True] + [False] * 4
    assert set(pm.how[1:]) == ({"name", "name+place"} if named else {"place"})
    s, t = triangle_pieces(corr, Fs, Ft)
    assert {tuple(p) for p in np.unique(np.stack([s, t], 1), axis=0).tolist()} == EXPECTED
    # Every target triangle of every piece is paired, and nothing is left as a warning.
    assert len(np.unique(corr.pairs[:, 1])) == len(Ft) and not pm.warnings
    # The fitted pieces lie on their counterparts.
    for p, q in pm.pairs.tolist():
        at = pm.source_labels == p
        centre_t = Vt[pm.target_labels == q].mean(axis=0)
        size = np.ptp(Vt[pm.target_labels == q], axis=0).max()
        assert np.linalg.norm(corr.V_source_deformed[at].mean(axis=0) - centre_t) < 0.05 * size


def test_markers_on_a_piece_are_honoured(heads):
    Vs, Fs, ps, Vt, Ft, pt = heads
    corr0 = correspond_heads(Vs, Fs, ps, Vt, Ft, pt, face_markers(Vs))
    eye_s = np.flatnonzero(corr0.pieces.source_labels == 1)[:3]
    eye_t = np.flatnonzero(corr0.pieces.target_labels == 4)[:3]
    markers = np.r_[face_markers(Vs), np.stack([eye_s, eye_t], axis=1)]
    corr = correspond_heads(Vs, Fs, ps, Vt, Ft, pt, markers)
    assert corr.pieces.marked.tolist() == [True, True, False, False, False]
    assert (1, 4) in {tuple(p) for p in corr.pieces.pairs.tolist()}
    np.testing.assert_allclose(corr.V_source_deformed[eye_s], Vt[eye_t], atol=1e-9)


def test_a_part_without_counterpart_gets_its_warning_and_nothing_else_moves(heads):
    Vs, Fs, ps, Vt, Ft, pt = heads
    base = correspond_heads(Vs, Fs, ps, Vt, Ft, pt, face_markers(Vs))
    # A hat on the target (far above the face), and no eye on the source.
    hat_V, hat_F = icosphere(1, 0.3)
    Vt2 = np.vstack([Vt, hat_V + [0, 1.8, 0]])
    Ft2 = np.vstack([Ft, hat_F + len(Vt)])
    pt2 = Parts((*pt.names, "hat"), np.r_[pt.of_triangle, np.full(len(hat_F), len(pt.names))])
    corr = correspond_heads(Vs, Fs, ps, Vt2, Ft2, pt2, face_markers(Vs))
    assert corr.pieces.warnings == (
        "1 target part(s) have no counterpart on the source: hat; they pair no triangles "
        "and follow the surface they sit on",)
    np.testing.assert_array_equal(corr.pairs, base.pairs)
    np.testing.assert_allclose(corr.V_source_deformed, base.V_source_deformed, atol=1e-12)
    # The source's eye without counterpart: named, carried along, paired with nothing.
    keep = np.flatnonzero(pt.of_triangle != pt.names.index("eye"))
    used = np.unique(Ft[keep])
    renum = np.full(len(Vt), -1)
    renum[used] = np.arange(len(used))
    corr = correspond_heads(Vs, Fs, ps, Vt[used], renum[Ft[keep]],
                            Parts(pt.names, pt.of_triangle[keep]), face_markers(Vs))
    assert corr.pieces.warnings == (
        "1 source part(s) have no counterpart on the target: eye; they follow the surface "
        "they sit on and pair no triangles",)
    eye = corr.pieces.source_labels == 1
    assert not np.isin(corr.pairs[:, 0], np.flatnonzero(eye[Fs[:, 0]])).any()


def test_a_piece_matching_two_equally_well_is_a_named_warning():
    # Two identical teeth on the target, one on the source, at the same distance from it.
    source = HEAD[:1] + (("tooth", 0.1, (0.0, -0.5, 0.7)),)
    target = HEAD[:1] + (("tooth", 0.1, (-0.04, -0.5, 0.7)), ("tooth", 0.1, (0.04, -0.5, 0.7)))
    Vs, Fs, ps = synthetic_head(source)
    Vt, Ft, pt = synthetic_head(target)
    corr = correspond_heads(Vs, Fs, ps, Vt, Ft, pt, face_markers(Vs))
    (tie, lone) = corr.pieces.warnings
    chosen = corr.pieces.piece_map[1]
    other = 3 - chosen
    assert tie == ("1 source part(s) match two target parts equally well by size and place; "
                   f"chosen: tooth -> tooth {chosen}/2 (or tooth {other}/2)")
    assert lone.startswith(f"1 target part(s) have no counterpart on the source: tooth {other}/2")


@pytest.mark.parametrize("side", ["source", "target"])
def test_the_piece_map_and_pairs_are_invariant_to_a_similarity_of_either_mesh(heads, side, rng):
    # The markers' rotation as fitted (``auto`` snaps it: only axis turns are followed).
    Vs, Fs, ps, Vt, Ft, pt = heads
    base = correspond_heads(Vs, Fs, ps, Vt, Ft, pt, face_markers(Vs), rotation="markers")
    R, s, t = random_rotation(rng), 3.7, np.array([5.0, -2.0, 11.0])
    if side == "source":
        corr = correspond_heads(s * Vs @ R.T + t, Fs, ps, Vt, Ft, pt, face_markers(Vs),
                                rotation="markers")
        expected = base.V_source_deformed
    else:
        corr = correspond_heads(Vs, Fs, ps, s * Vt @ R.T + t, Ft, pt, face_markers(Vs),
                                rotation="markers")
        expected = s * base.V_source_deformed @ R.T + t
    np.testing.assert_array_equal(corr.pieces.pairs, base.pieces.pairs)
    np.testing.assert_array_equal(corr.pairs, base.pairs)
    size = np.ptp(expected, axis=0).max()
    assert np.abs(corr.V_source_deformed - expected).max() < 1e-8 * size


def test_the_cli_takes_a_whole_head_with_face_markers_only(heads, tmp_path, capsys):
    Vs, Fs, ps, Vt, Ft, pt = heads

    def with_materials(path, V, F, parts):
        order = np.argsort(parts.of_triangle, kind="stable")
        lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in V]
        for k, f in enumerate(order.tolist()):
            if k == 0 or parts.of_triangle[f] != parts.of_triangle[order[k - 1]]:
                lines.append(f"usemtl {parts.names[parts.of_triangle[f]]}")
            lines.append("f " + " ".join(str(i + 1) for i in F[f]))
        path.write_text("\n".join(lines) + "\n")
        return path

    src = with_materials(tmp_path / "src.obj", Vs, Fs, ps)
    tgt = with_materials(tmp_path / "tgt.obj", Vt, Ft, pt)
    markers = tmp_path / "m.yml"
    markers.write_text("markers:\n" + "".join(f'  - "{i}:{i}"\n' for i in range(10)))
    code, out, err = run_cli(["correspond", src, tgt, markers, "--out", tmp_path / "out"],
                             capsys)
    assert code == 0, err
    assert "parts: 5 source pieces -> 5 target pieces: 1 by markers, 1 by name, 3 by " \
           "name+place\nparts: face -> face, by markers\nparts: eye -> eye, by name\n" \
           "parts: tooth (3) -> tooth (3), by name+place\n" in out
    from deftransfer.io.correspondence_file import load_correspondence

    stored = load_correspondence(tmp_path / "out" / "correspondence.npz")
    assert {tuple(p) for p in stored.pieces.pairs.tolist()} == EXPECTED
    assert stored.pieces.target_names == ("face", "tooth", "tooth", "tooth", "eye")
    # The page's JSON escapes <, > and non-ASCII or not, as plotly's encoder (orjson or
    # json) does: the annotation's text is read back as JSON.
    page = (tmp_path / "out" / "correspondence.html").read_text(encoding="utf-8")
    (text,) = re.findall(r'"(part map[^"]*)"', page)
    assert json.loads(f'"{text}"') == (
        "part map (source → target)<br>face → face, by markers<br>"
        "eye → eye, by name<br>tooth (3) → tooth (3), by name+place")


# ---------------------------------------------------------------------------------------
# The ICT FaceKit head (../shared/data/ict-head): one correspondence per session.

ICT = DATA / "ict-head"


@pytest.fixture(scope="session")
def ict_head():
    sys.path.insert(0, str(ROOT / "scripts"))
    from head_case import build_head_case

    case = build_head_case(ICT)
    t0 = time.perf_counter()
    corr = correspond(V_source=case.V_source, F_source=case.F_source, V_target=case.V_target,
                      F_target=case.F_target, markers=case.markers,
                      parts_source=case.parts_source, parts_target=case.parts_target)
    return case, corr, time.perf_counter() - t0


@pytest.mark.data
@needs_data("ict-head/generic_neutral_mesh.obj", "ict-head/vertex_indices.json")
def test_the_ict_head_pairs_every_part_with_its_own_from_the_68_landmarks(ict_head):
    case, corr, _ = ict_head
    pm = corr.pieces
    assert len(pm.source_names) == len(pm.target_names) == 56 and len(pm.pairs) == 56
    # Every target triangle is paired, and only with triangles of the part it came from.
    source_piece = pm.source_labels[case.F_source[:, 0]]
    right = source_piece[case.piece_truth]
    got = source_piece[corr.pairs[:, 0]]
    assert len(np.unique(corr.pairs[:, 1])) == len(case.F_target)
    assert (got == right[corr.pairs[:, 1]]).all()


def test_a_target_piece_the_marked_surface_covers_joins_it():
    # One tube on the source; the same tube cut in two on the target, markers on one half.
    from helpers import cylinder

    Vs, Fs = cylinder(8, 10)
    cut = 40
    upper = Fs[(Fs >= cut).all(1)]
    Vt = np.vstack([Vs, Vs[cut : cut + 10]])
    Ft = np.vstack([Fs[(Fs < cut + 10).all(1)],
                    np.where(upper < cut + 10, upper - cut + len(Vs), upper)])
    corr = correspond(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft,
                      markers=[(0, 0), (5, 5), (22, 22)])
    assert corr.pieces.pairs.tolist() == [[0, 0], [0, 1]]
    assert corr.pieces.how == ("markers", "surface") and not corr.pieces.warnings
    assert len(np.unique(corr.pairs[:, 1])) == len(Ft)


def test_a_piece_is_named_after_the_part_most_of_its_triangles_are_in():
    from deftransfer.pieces import mesh_pieces

    F = np.array([[4, 5, 6], [5, 6, 7], [6, 7, 8], [0, 1, 2], [1, 2, 3]])
    parts = Parts(("a", "b", "c"), np.array([2, 2, 0, 1, 0]))
    pieces = mesh_pieces(10, F, np.arange(5), parts)
    # Numbered by lowest vertex; a tie goes to the part named first; vertex 9 is loose.
    assert pieces.names == ("a", "c")
    assert pieces.labels.tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 1, -1]
    assert pieces.of_triangle.tolist() == [1, 1, 1, 0, 0]
    assert pieces.vertices(1).tolist() == [4, 5, 6, 7, 8]
    assert pieces.labels_text == ("a", "c")


def test_a_head_onto_itself_moved_gives_the_target_back_piece_by_piece(rng):
    Vs, Fs, ps = synthetic_head()
    R, s, t = random_rotation(rng), 0.3, np.array([1.0, 2.0, -3.0])
    Vt = s * Vs @ R.T + t
    corr = correspond_heads(Vs, Fs, ps, Vt, Fs, ps, face_markers(Vs), rotation="markers")
    assert np.abs(corr.V_source_deformed - Vt).max() < 1e-9 * s
    own = corr.pairs[corr.pairs[:, 0] == corr.pairs[:, 1]]
    assert len(np.unique(own[:, 0])) == len(Fs)  # every triangle paired with itself

import sys

import numpy as np
import pytest
import scipy.sparse as sp
from helpers import (
    DATA,
    MARKERS,
    ROOT,
    bend,
    cylinder,
    icosphere,
    needs_data,
    random_rotation,
    rel_error,
    sphere_to_ellipsoid,
    split_face,
    transfer_files,
)
from scipy.sparse.linalg import spsolve

from deftransfer import Settings, Transfer, correspond
from deftransfer.errors import ConfigError
from deftransfer.geometry import bbox_diagonal, deformation_gradients, frame_inverses
from deftransfer.io import read_config, read_obj, read_obj_pose
from deftransfer.linalg import BACKENDS, backend_available, cholmod_available
from deftransfer.settings import POSE_BATCH, Constraints
from deftransfer.similarity import Similarity
from deftransfer.sparse_operators import frame_operator, gradient_operator, stacked_transposes

needs_cholmod = pytest.mark.skipif(not cholmod_available(), reason="scikit-sparse not installed")


def two_parts():
    V1, F1 = icosphere(2)
    V2, F2 = cylinder()
    return np.vstack([V1, V2 * 0.5 + [3, 0, 0]]), np.vstack([F1, F2 + len(V1)])


def identity_markers(V, k=12, seed=0):
    idx = np.random.default_rng(seed).choice(len(V), k, replace=False)
    return np.stack([idx, idx], axis=1)


def poses_of(V, rng, count=4):
    out = []
    for i in range(count):
        R = random_rotation(rng)
        out.append(bend(V, 0.3 * (i + 1)) @ R.T * (1 + 0.2 * i) + rng.standard_normal(3))
    return np.stack(out)


@pytest.fixture(scope="module")
def corresponded():
    """``correspond(**inputs)``, computed once per distinct inputs in this module (several
    tests start from the same meshes and markers)."""
    made = {}

    def get(**inputs):
        key = tuple((name, repr(value) if isinstance(value, Settings) else
                     (np.asarray(value).shape, np.asarray(value).tobytes()))
                    for name, value in sorted(inputs.items()))
        if key not in made:
            made[key] = correspond(**inputs)
        return made[key]

    return get


@pytest.mark.parametrize("pair_weight", ["count", "area"])
@pytest.mark.parametrize("solver", ["splu", pytest.param("cholmod", marks=needs_cholmod)])
def test_identity_transfer_reproduces_every_pose(rng, solver, pair_weight):
    V, F = two_parts()
    markers = identity_markers(V)
    markers = np.vstack([markers, [[170, 170]]])  # one on the cylinder too
    corr = correspond(V_source=V, F_source=F, V_target=V, F_target=F, markers=markers,
                      settings=Settings(solver=solver))
    assert np.abs(corr.V_source_deformed - V).max() < 1e-9 * bbox_diagonal(V)
    same = corr.pairs[corr.pairs[:, 0] == corr.pairs[:, 1]]
    assert len(same) == len(F)
    solver_ = Transfer(V_source=V, F_source=F, V_target=V, F_target=F, pairs=corr.pairs,
                       markers=markers, solver=solver, pair_weight=pair_weight)
    poses = poses_of(V, rng)
    out = solver_.transfer_many(poses)
    for pose, got in zip(poses, out, strict=True):
        # Per part a pose is reproduced up to a translation; placement fixes that too
        # where the part's markers move rigidly with it (all markers are identities here).
        assert np.abs(got - pose).max() < 1e-9 * bbox_diagonal(pose)


def test_reference_pose_gives_target_reference():
    Vs, Fs = icosphere(2)
    Vt, Ft = cylinder(10, 16)
    Vt = Vt * [0.8, 0.6, 0.8] - [0, 0.9, 0]
    markers = np.array([[0, 0], [3, 150], [5, 8], [11, 100]])
    corr = correspond(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers)
    solver = Transfer(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, pairs=corr.pairs,
                      markers=markers)
    out = solver.transfer(Vs)
    assert np.abs(out - Vt).max() < 1e-9 * bbox_diagonal(Vt)


@pytest.mark.parametrize("pair_weight", ["count", "area"])
def test_similarity_pose_transfers_as_similarity(rng, pair_weight):
    Vs, Fs = icosphere(2)
    Vt, Ft = icosphere(3)
    Vt = Vt * [1.0, 1.5, 0.7]
    markers = np.array([[0, 0], [1, 1], [2, 2], [3, 3], [7, 7]])
    corr = correspond(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers)
    solver = Transfer(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, pairs=corr.pairs,
                      markers=markers, pair_weight=pair_weight)
    A = 1.7 * random_rotation(rng)
    t = np.array([0.3, -2.0, 5.0])
    out = solver.transfer(Vs @ A.T + t)
    # In the target's frame the map is R A R^T, R the rest-pose similarity's rotation:
    # so is every source gradient.
    sim = solver.similarity
    R_A_Rt = sim.rotation @ A @ sim.rotation.T
    assert np.abs(solver.gradients(Vs @ A.T + t) - R_A_Rt).max() < 1e-10
    expected = Vt @ (sim.rotation @ A @ sim.rotation.T).T
    got = out - out.mean(0)
    assert np.abs(got - (expected - expected.mean(0))).max() < 1e-8 * bbox_diagonal(expected)
    # Placed: the target's markers move on average as s R times the source's markers do.
    moved_s = (Vs[markers[:, 0]] @ A.T + t - Vs[markers[:, 0]]).mean(0)
    moved_t = (out[markers[:, 1]] - Vt[markers[:, 1]]).mean(0)
    np.testing.assert_allclose(moved_t, sim.apply_vectors(moved_s), atol=1e-9)


@pytest.mark.parametrize("pair_weight", ["count", "area"])
def test_factor_once_equals_fresh_solve(rng, pair_weight):
    Vs, Fs = icosphere(2)
    Vt, Ft = icosphere(2)
    Vt = Vt * [1.2, 0.8, 1.0]
    markers = identity_markers(Vs, 6)
    corr = correspond(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers)
    pairs = corr.pairs[::2]  # leave target triangles uncovered on purpose
    extra = pairs[::3].copy()  # and give some a second pair, with another source triangle
    extra[:, 0] = (extra[:, 0] + 1) % len(Fs)
    pairs = np.vstack([pairs, extra])
    solver = Transfer(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, pairs=pairs,
                      markers=markers, solver="splu", pair_weight=pair_weight)
    assert len(solver.uncovered_target_triangles) > 0
    pose = bend(Vs, 0.7)
    got = solver.transfer(pose)

    # The paper's system, assembled directly with fourth vertices as unknowns, with the
    # source gradients taken in the target's frame (source and pose mapped by the similarity).
    n, m = len(Vt), len(Ft)
    sim = solver.similarity
    S = deformation_gradients(sim.apply(pose), Fs, frame_inverses(sim.apply(Vs), Fs))
    # Uncovered triangles: the harmonic fill of the covered ones' mean gradients.
    count = np.bincount(pairs[:, 1], minlength=m)
    mean = np.zeros((m, 3, 3))
    np.add.at(mean, pairs[:, 1], S[pairs[:, 0]])
    covered = count > 0
    mean[covered] /= count[covered, None, None]
    from deftransfer.geometry import triangle_adjacency
    from deftransfer.sparse_operators import pair_laplacian

    L = pair_laplacian(triangle_adjacency(Ft), m).toarray()
    U, C = np.flatnonzero(~covered), np.flatnonzero(covered)
    fill = np.linalg.solve(L[np.ix_(U, U)], -L[np.ix_(U, C)] @ mean[C].reshape(len(C), 9))
    mean[U] = fill.reshape(-1, 3, 3)
    rows_pairs = np.r_[pairs[:, 1], U]
    targets = np.r_[S[pairs[:, 0]], mean[U]] if len(U) else S[pairs[:, 0]]
    G = frame_operator(Ft, frame_inverses(Vt, Ft), n)
    sel = sp.csr_matrix((np.ones(3 * len(rows_pairs)), (np.arange(3 * len(rows_pairs)),
                         (3 * rows_pairs[:, None] + np.arange(3)).ravel())),
                        shape=(3 * len(rows_pairs), 3 * m))
    # Row weights: 1 per pair and per uncovered triangle ("count"), or the triangle's
    # area shared equally among its pairs ("area"; the areas' scale does not matter).
    area = np.linalg.norm(np.cross(Vt[Ft[:, 1]] - Vt[Ft[:, 0]], Vt[Ft[:, 2]] - Vt[Ft[:, 0]]),
                          axis=1)
    w = np.ones(len(rows_pairs))
    if pair_weight == "area":
        w = area[rows_pairs] / np.maximum(count[rows_pairs], 1)
    sel = sp.diags(np.repeat(np.sqrt(w), 3)) @ sel
    A = (sel @ G).tocsc()
    b = np.repeat(np.sqrt(w), 3)[:, None] * stacked_transposes(targets)
    fixed = markers[0, 1]
    keep = np.r_[np.arange(n) != fixed, np.ones(m, bool)]
    A_f = A[:, keep]
    x = np.zeros((n + m, 3))
    x[keep] = np.column_stack([spsolve((A_f.T @ A_f).tocsc(), A_f.T @ b[:, c]) for c in range(3)])
    x = x[:n]
    want = Vt[markers[:, 1]] + sim.apply_vectors(pose[markers[:, 0]] - Vs[markers[:, 0]])
    shift = want.mean(0) - x[markers[:, 1]].mean(0)
    np.testing.assert_allclose(got, x + shift, atol=1e-9 * bbox_diagonal(Vt))


def test_gradient_operator_is_frame_operator_with_fourth_vertex_eliminated(rng):
    # For the optimal fourth vertex, the frame operator's residual equals the
    # tangential operator's residual: minimise over d for one triangle by hand.
    V, F = icosphere(1)
    W = frame_inverses(V, F)
    G4 = frame_operator(F, W, len(V))
    G3 = gradient_operator(F, W, len(V))
    X = bend(V, 0.8)
    B = stacked_transposes(rng.standard_normal((len(F), 3, 3)))
    m, n = len(F), len(V)
    # Optimal fourth vertices: each appears in its own three rows only.
    D = G4[:, n:].tocsc()
    r = B - G4[:, :n] @ X
    d = np.stack([np.linalg.lstsq(D[3 * i : 3 * i + 3, [i]].toarray(), r[3 * i : 3 * i + 3],
                                  rcond=None)[0][0] for i in range(m)])
    full = ((G4 @ np.vstack([X, d]) - B) ** 2).sum()
    reduced_rows = G3 @ X - B
    # Project out the normal direction (W's third row) per triangle from the residual.
    g3 = W[:, 2, :]
    g3 = g3 / np.linalg.norm(g3, axis=1, keepdims=True)
    R = reduced_rows.reshape(m, 3, 3)
    R = R - g3[:, :, None] * np.einsum("ij,ijk->ik", g3, R)[:, None, :]
    np.testing.assert_allclose(full, (R**2).sum(), rtol=1e-10)


def _backend_results(corresponded, solver: str, rng) -> tuple[np.ndarray, np.ndarray]:
    """The deformed source and one transferred pose, solved with ``solver``."""
    Vs, Fs = icosphere(2)
    Vt, Ft = icosphere(3)
    # Noise breaks mirror symmetries, whose exact ties in the closest-point search
    # either backend may resolve either way.
    Vt = Vt * [1.3, 1.0, 0.8] + 0.01 * rng.standard_normal(Vt.shape)
    markers = identity_markers(Vs, 8)
    corr = corresponded(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers,
                        settings=Settings(solver=solver))
    t = Transfer(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, pairs=corr.pairs,
                 markers=markers, solver=solver)
    assert corr.stats["backend"] == t.backend == solver  # not SuperLU compared with itself
    return corr.V_source_deformed, t.transfer(bend(Vs, 0.5))


@pytest.mark.parametrize("solver", [b for b in BACKENDS if b not in ("auto", "splu")])
def test_every_backend_gives_superlus_result(corresponded, solver):
    if not backend_available(solver):
        pytest.skip(f"backend {solver} is not installed")
    # SuperLU (always there) is the reference; the same seed gives the same meshes.
    deformed, posed = _backend_results(corresponded, solver, np.random.default_rng(7))
    deformed_lu, posed_lu = _backend_results(corresponded, "splu", np.random.default_rng(7))
    np.testing.assert_allclose(deformed, deformed_lu, atol=1e-9)
    np.testing.assert_allclose(posed, posed_lu, atol=1e-9)


def test_walking_forward_moves_the_target_forward():
    Vs, Fs = icosphere(2)
    Vt, Ft = icosphere(2)
    Vt = Vt * 2
    markers = identity_markers(Vs, 6)
    corr = correspond(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers)
    solver = Transfer(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, pairs=corr.pairs,
                      markers=markers)
    out = solver.transfer_many(np.stack([Vs + [0, 0, z] for z in (0.0, 1.0, 2.0)]))
    # A target twice the source's size walks twice as far.
    np.testing.assert_allclose(out[1] - out[0], np.broadcast_to([0, 0, 2.0], Vt.shape), atol=1e-9)
    np.testing.assert_allclose(out[2] - out[0], np.broadcast_to([0, 0, 4.0], Vt.shape), atol=1e-9)


def _every_path_case():
    """A sphere with markers, a cylinder without (placed by its pairs), a small sphere no
    pair covers (isolated: identity gradients), a third of the triangles uncovered, a few
    paired twice, a lonely vertex and one in a degenerate triangle (orphans), every kind of
    constraint, and poses that hold half of the sphere still."""
    V1, F1 = icosphere(2)
    V2, F2 = cylinder()
    V3, F3 = icosphere(1)
    Vs = np.vstack([V1, V2 * 0.5 + [3, 0, 0], V3 * 0.3 + [-3, 0, 0]])
    Fs = np.vstack([F1, F2 + len(V1), F3 + len(V1) + len(V2)])
    Vt = np.vstack([Vs * [1.2, 0.9, 1.0], [[5.0, 5, 5]], [(Vs[0] + Vs[1]) * [0.6, 0.45, 0.5]]])
    Ft = np.vstack([Fs, [[0, 1, len(Vt) - 1]]])
    paired = np.arange(len(F1) + len(F2))
    pairs = np.stack([paired, paired], 1)
    pairs = np.vstack([pairs[paired % 3 != 0], pairs[:40] + [1, 0]])
    markers = np.stack([np.arange(0, len(V1), 15)] * 2, 1)
    poses = np.stack([bend(Vs, 0.2 * (i + 1)) + 0.1 * i for i in range(9)])
    poses[2:5, : len(V1) // 2] = Vs[: len(V1) // 2]
    constraints = Constraints(follow=[[3, 3]], fixed=[7], still=True)
    solver = Transfer(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, pairs=pairs,
                      markers=markers, constraints=constraints, solver="splu")
    assert solver.isolated_uncovered and len(solver.uncovered_target_triangles) > 80
    return solver, poses


@pytest.mark.data
@needs_data("sumner/markers-horse-camel.yml", "sumner/camel-poses/camel-reference.obj")
def test_horse_to_camel_poses_are_bit_identical_however_they_are_chunked(horse_camel_corr):
    # The backends' multi-column solves round differently with the number of columns
    # (CHOLMOD, SuperLU: 1.5e-15 here), so this needs the real factor and size. Chunks of
    # 1, 7 and POSE_BATCH (what the pipeline streams) of 20 poses, each chunking with a
    # short last chunk, and the poses' frames blocked differently for each length.
    case = horse_camel_corr
    horse, camel, corr = case.horse, case.camel, case.corr
    raw = np.stack([read_obj_pose(p, horse) for p in case.config.source_poses])
    poses = raw[np.arange(20) % len(raw)] * (1 + 1e-3 * np.arange(20))[:, None, None]
    solver = Transfer(V_source=horse.V, F_source=horse.F, V_target=camel.V, F_target=camel.F,
                      pairs=corr.pairs, markers=corr.markers, similarity=corr.similarity)
    _assert_chunking_changes_nothing(solver, poses, (1, 7, POSE_BATCH))


def test_every_constraint_and_fill_path_is_bit_identical_however_poses_are_chunked():
    solver, poses = _every_path_case()
    _assert_chunking_changes_nothing(solver, poses, (1, 2, 7))
    assert solver.factorisations == 2  # poses 2-4 hold a still set of their own


def test_timings_name_every_stage_a_pose_goes_through():
    solver, poses = _every_path_case()
    solver.transfer_many(poses[:3])
    assert set(solver.timings) == {"frames", "rhs", "still", "factorisation", "solve",
                                   "contacts", "placement", "pieces"}
    assert min(solver.timings.values()) >= 0


def _assert_chunking_changes_nothing(solver, poses, sizes):
    whole = solver.transfer_many(poses)
    assert np.isfinite(whole).all()
    for size in sizes:
        chunked = np.concatenate([solver.transfer_many(poses[i:i + size])
                                  for i in range(0, len(poses), size)])
        np.testing.assert_array_equal(chunked, whole)
    np.testing.assert_array_equal(solver.transfer(poses[-1]), whole[-1])


def test_one_shot_function_equals_the_solver(rng):
    from deftransfer import transfer_poses

    Vs, Fs = icosphere(2)
    markers = identity_markers(Vs, 6)
    corr = correspond(V_source=Vs, F_source=Fs, V_target=Vs * 2, F_target=Fs, markers=markers)
    poses = poses_of(Vs, rng, 2)
    solver = Transfer(V_source=Vs, F_source=Fs, V_target=Vs * 2, F_target=Fs,
                      pairs=corr.pairs, markers=markers)
    np.testing.assert_array_equal(
        transfer_poses(V_source=Vs, F_source=Fs, V_target=Vs * 2, F_target=Fs,
                       pairs=corr.pairs, markers=markers, poses=poses),
        solver.transfer_many(poses),
    )


# --------------------------------------------------------------------------------------
# Pair weights: once per pair (the paper's) or by the target triangle's area


def _wide_tube():
    """The test cylinder (all triangles congruent) as source, and as target 1.5 times as
    wide (still all one area, but not similar: the transfer has residuals to weigh)."""
    V, F = cylinder(8, 12)
    return V, F, V * [1.5, 1.0, 1.5], F


def centroid_split(V, F, region):
    """Each triangle of ``region`` split in three at its centroid (appended vertices)."""
    r = np.flatnonzero(region)
    g = len(V) + np.arange(len(r))
    a, b, c = F[r].T
    children = np.concatenate([np.stack(t, axis=1) for t in ((a, b, g), (b, c, g), (c, a, g))])
    return np.vstack([V, V[F[r]].mean(axis=1)]), np.vstack([F[~region], children]), r


def _weighted(pair_weight, **kw):
    return Transfer(pair_weight=pair_weight, solver="splu", **kw)


@pytest.mark.parametrize("pairs_per_triangle", [1, 2])
def test_area_equals_count_where_every_triangle_has_one_area_and_as_many_pairs(
    rng, pairs_per_triangle
):
    Vs, Fs, Vt, Ft = _wide_tube()
    same = np.stack([np.arange(len(Ft))] * 2, axis=1)
    nxt = same.copy()
    nxt[:, 0] = (nxt[:, 0] + 1) % len(Fs)  # a second source triangle for each
    pairs = same if pairs_per_triangle == 1 else np.vstack([same, nxt])
    kw = dict(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, pairs=pairs,
              markers=identity_markers(Vs, 8))
    poses = poses_of(Vs, rng, 2)
    count = _weighted("count", **kw).transfer_many(poses)
    area = _weighted("area", **kw).transfer_many(poses)
    np.testing.assert_allclose(area, count, atol=1e-10 * bbox_diagonal(Vt))


def test_area_does_not_weigh_a_triangle_more_for_repeating_its_pairs(rng):
    # The upper half's pairs twice: "count" weighs that half double, "area" keeps each
    # triangle's weight its area (divided among its pairs), so nothing changes.
    Vs, Fs, Vt, Ft = _wide_tube()
    once = np.stack([np.arange(len(Ft))] * 2, axis=1)
    upper = once[Vt[Ft].mean(axis=1)[:, 1] > 1.5]
    kw = dict(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft,
              markers=identity_markers(Vs, 8))
    pose = bend(Vs, 0.9)
    for weight, changes in (("count", True), ("area", False)):
        plain = _weighted(weight, pairs=once, **kw).transfer(pose)
        twice = _weighted(weight, pairs=np.vstack([once, upper]), **kw).transfer(pose)
        moved = np.abs(twice - plain).max() / bbox_diagonal(Vt)
        assert (moved > 1e-4) if changes else (moved < 1e-10), (weight, moved)


def test_area_makes_refining_a_region_of_the_target_change_nothing(rng):
    # The upper half split at its centroids (three times as many triangles there, the
    # same surface): under "area" its integral, hence the result, is the same as on the
    # unrefined target; "count" weighs the refined half three times as much as before.
    Vs, Fs, Vt, Ft = _wide_tube()
    markers = identity_markers(Vs, 8)
    region = Vt[Ft].mean(axis=1)[:, 1] > 1.5
    V_fine, F_fine, split = centroid_split(Vt, Ft, region)
    # Each child triangle pairs with its parent's source triangle.
    parent = np.r_[np.flatnonzero(~region), np.tile(split, 3)]
    fine_pairs = np.stack([parent, np.arange(len(F_fine))], axis=1)
    coarse_pairs = np.stack([np.arange(len(Ft))] * 2, axis=1)
    poses = poses_of(Vs, rng, 3)
    n, size = len(Vt), bbox_diagonal(Vt)
    fine = {}
    for weight, changes in (("count", True), ("area", False)):
        coarse = _weighted(weight, V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft,
                           pairs=coarse_pairs, markers=markers).transfer_many(poses)
        fine[weight] = _weighted(weight, V_source=Vs, F_source=Fs, V_target=V_fine,
                                 F_target=F_fine, pairs=fine_pairs,
                                 markers=markers).transfer_many(poses)
        moved = np.abs(fine[weight][:, :n] - coarse).max() / size
        assert (moved > 1e-4) if changes else (moved < 1e-9), (weight, moved)
    # Under "area" the new vertices sit at their posed parents' centroids.
    np.testing.assert_allclose(fine["area"][:, n:], fine["area"][:, Ft[split]].mean(axis=2),
                               atol=1e-9 * size)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: Settings(pair_weight="areas"),
         r"setting pair_weight: expected 'count' or 'area', found 'areas'"),
        (lambda: Settings.from_mapping({"pair_weight": 1}, "job.yml: settings"),
         r"job\.yml: settings: setting pair_weight: expected 'count' or 'area', found 1"),
        (lambda: Transfer(V_source=np.eye(3), F_source=[[0, 1, 2]], V_target=np.eye(3),
                          F_target=[[0, 1, 2]], pairs=[[0, 0]], markers=[[0, 0]],
                          pair_weight="volume"),
         r"pair_weight: expected 'count' or 'area', found 'volume'"),
    ],
)
def test_a_bad_pair_weight_is_refused(make, match):
    with pytest.raises(ConfigError, match=match):
        make()


# --------------------------------------------------------------------------------------
# Frame, size and placement invariance (the rest-pose similarity)


def _run(corresponded, Vs, Fs, Vt, Ft, markers, poses, constraints=None):
    """Correspond and transfer with the markers' rotation fit as it is (``auto`` snaps it, so
    only axis-aligned turns are followed exactly by default)."""
    corr = corresponded(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers,
                        settings=Settings(rotation="markers"))
    solver = Transfer(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, pairs=corr.pairs,
                      markers=markers, similarity=corr.similarity, constraints=constraints)
    return corr, solver.transfer_many(poses)


def _similarity(rng, scale):
    return Similarity(scale, random_rotation(rng), rng.normal(size=3) * 10)


@pytest.mark.parametrize("scale", [1.7, 100.0, 0.01])
def test_moving_the_target_by_a_similarity_moves_every_result_by_it(corresponded, rng, scale):
    Vs, Fs, Vt, Ft, markers, poses = sphere_to_ellipsoid(rng)
    corr, out = _run(corresponded, Vs, Fs, Vt, Ft, markers, poses)
    B = _similarity(rng, scale)
    corr_b, out_b = _run(corresponded, Vs, Fs, B.apply(Vt), Ft, markers, poses)
    np.testing.assert_array_equal(corr_b.pairs, corr.pairs)
    size = bbox_diagonal(B.apply(Vt))
    assert np.abs(out_b - B.apply(out)).max() < 1e-9 * size
    assert corr_b.similarity.scale == pytest.approx(scale * corr.similarity.scale, rel=1e-12)


def test_moving_the_source_and_its_poses_by_a_similarity_changes_nothing(corresponded, rng):
    Vs, Fs, Vt, Ft, markers, poses = sphere_to_ellipsoid(rng)
    corr, out = _run(corresponded, Vs, Fs, Vt, Ft, markers, poses)
    C = _similarity(rng, 0.2)
    corr_c, out_c = _run(corresponded, C.apply(Vs), Fs, Vt, Ft, markers, C.apply(poses))
    np.testing.assert_array_equal(corr_c.pairs, corr.pairs)
    assert np.abs(out_c - out).max() < 1e-9 * bbox_diagonal(Vt)


#: Every input in millimetres instead of metres, or the reverse.
UNITS = [1000.0, 0.001]


def _cap_pose(V):
    """``V`` with only the cap around +y moved (like a blendshape that moves one eye)."""
    pose = V.copy()
    pose[V[:, 1] > 0.6] += [0.0, 0.2, 0.05]
    return pose


@pytest.mark.parametrize(
    "constraints",
    [None, Constraints(follow=[[20, 30], [40, 50]]), Constraints(fixed=[100, 101]),
     Constraints(still=True)],
    ids=["none", "follow", "fixed", "still"],
)
@pytest.mark.parametrize("units", UNITS)
def test_changing_the_units_of_every_input_scales_every_transferred_pose(corresponded, rng, units,
                                                                          constraints):
    # Slivers (relative area 1e-5) are what made the rounding of the change of units show:
    # while they took part in the solves, it moved the poses by up to 9e-7 of the size.
    Vs, Fs, Vt, Ft, markers, poses = sphere_to_ellipsoid(rng, sliver=1e-5)
    # The cap pose with round-off on every vertex, as exported blendshapes have: `still`
    # must take it in at every scale.
    cap = _cap_pose(Vs) + 1e-8 * rng.standard_normal(Vs.shape)
    poses = np.vstack([poses, cap[None]])
    _, out = _run(corresponded, Vs, Fs, Vt, Ft, markers, poses, constraints)
    _, out_u = _run(corresponded, Vs * units, Fs, Vt * units, Ft, markers, poses * units,
                    constraints)
    assert np.abs(out_u / units - out).max() < 1e-9 * bbox_diagonal(Vt)
    if constraints is not None and constraints.still is not None:  # the case is not empty
        assert (out[-1] == Vt).all(axis=1).sum() > len(Vt) // 3


@pytest.mark.data
@needs_data("lowpoly/markers-cat-dog.yml", "lowpoly/dog/dog_reference.obj")
@pytest.mark.parametrize("units", UNITS)
def test_changing_the_units_of_the_lowpoly_cat_and_dog_scales_every_result(corresponded, units):
    # The dog has two slivers (relative area 3.8e-6): while they took part in the
    # transfer, x1000 moved its poses by 5e-6 of its size and x0.001 by 4e-5.
    config = read_config(DATA / "lowpoly" / "markers-cat-dog.yml")
    cat, dog = read_obj(config.source_reference), read_obj(config.target_reference)
    # Every ninth frame of the run, at the reference's scale (exported at 1/10 of it).
    poses = 10 * np.stack([read_obj_pose(p, cat) for p in config.source_poses[::9]])
    corr, out = _run(corresponded, cat.V, cat.F, dog.V, dog.F, config.markers, poses)
    corr_u, out_u = _run(corresponded, cat.V * units, cat.F, dog.V * units, dog.F, config.markers,
                         poses * units)
    size = bbox_diagonal(dog.V)
    np.testing.assert_array_equal(corr_u.pairs, corr.pairs)
    assert np.abs(corr_u.V_source_deformed / units - corr.V_source_deformed).max() < 1e-9 * size
    assert np.abs(out_u / units - out).max() < 1e-9 * size


def test_a_similar_copy_with_identity_pairs_takes_exactly_the_mapped_poses(rng):
    V, F = two_parts()
    B = _similarity(rng, 1.7)
    markers = np.vstack([identity_markers(V), [[170, 170], [180, 180], [190, 190]]])
    pairs = np.stack([np.arange(len(F))] * 2, axis=1)
    solver = Transfer(V_source=V, F_source=F, V_target=B.apply(V), F_target=F, pairs=pairs,
                      markers=markers)
    poses = poses_of(V, rng)
    out = solver.transfer_many(poses)
    assert np.abs(out - B.apply(poses)).max() < 1e-9 * bbox_diagonal(B.apply(V))


# --------------------------------------------------------------------------------------
# Vertex constraints (paper Sec. 6)


def _constrained(corresponded, rng, constraints):
    Vs, Fs, Vt, Ft, markers, poses = sphere_to_ellipsoid(rng)
    corr = corresponded(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers)
    solver = Transfer(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, pairs=corr.pairs,
                      markers=markers, similarity=corr.similarity, constraints=constraints)
    return solver, Vs, Vt, poses


def test_follow_and_fixed_hold_exactly_with_one_factorisation(corresponded, rng):
    follow = np.array([[20, 30], [40, 50]])
    fixed = np.array([100, 101])
    solver, Vs, Vt, poses = _constrained(corresponded, rng, Constraints(follow=follow, fixed=fixed))
    out = solver.transfer_many(poses)
    motion = solver.similarity.apply_vectors(poses[:, follow[:, 0]] - Vs[follow[:, 0]])
    np.testing.assert_allclose(out[:, follow[:, 1]], Vt[follow[:, 1]] + motion, atol=1e-12)
    np.testing.assert_array_equal(out[:, fixed], np.broadcast_to(Vt[fixed], (3, 2, 3)))
    assert solver.factorisations == 1
    free = solver.transfer_many(poses)  # the same set again: still one factorisation
    np.testing.assert_array_equal(free, out)
    assert solver.factorisations == 1


def test_follow_keeps_a_standing_foot_standing(corresponded, rng):
    # The source's vertex 20 stands still while the rest bends: its target stays put.
    solver, Vs, Vt, poses = _constrained(corresponded, rng, Constraints(follow=[[20, 30]]))
    poses = poses - (poses[:, 20] - Vs[20])[:, None, :]
    out = solver.transfer_many(poses)
    np.testing.assert_allclose(out[:, 30], np.broadcast_to(Vt[30], (3, 3)), atol=1e-12)


def test_still_leaves_vertices_whose_source_does_not_move_exactly_at_rest(corresponded, rng):
    Vs, Fs, Vt, Ft, markers, _ = sphere_to_ellipsoid(rng)
    pose = _cap_pose(Vs)
    corr = corresponded(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers)
    kw = dict(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, pairs=corr.pairs,
              markers=markers, similarity=corr.similarity)
    plain = Transfer(**kw).transfer(pose)
    solver = Transfer(**kw, constraints=Constraints(still=True))
    still = solver.still_vertices(pose)
    out = solver.transfer(pose)
    assert 0.3 * len(Vt) < still.sum() < len(Vt)
    np.testing.assert_array_equal(out[still], Vt[still])
    assert np.abs(plain[still] - Vt[still]).max() > 1e-4  # without it the rest drifts
    moved = np.linalg.norm(out - Vt, axis=1)
    assert moved[Vt[:, 1] > 0.9 * Vt[:, 1].max()].min() > 0.1  # the cap still moves
    # The reference pose: everything is still, nothing left to factorise.
    np.testing.assert_array_equal(solver.transfer(Vs), Vt)
    assert solver.factorisations == 2


def test_still_sets_in_the_shared_order_equal_a_fresh_factorisation_of_each(corresponded, rng):
    """Blendshapes: each still set factorised in the base factorisation's order equals
    its own fresh factorisation (and the `fixed` constraint of the same vertices) to 1e-9."""
    Vs, Fs, Vt, Ft, markers, _ = sphere_to_ellipsoid(rng)
    corr = corresponded(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers)
    kw = dict(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, pairs=corr.pairs,
              markers=markers, similarity=corr.similarity)
    poses = np.stack([_cap_pose(Vs), bend(Vs, 0.3), _cap_pose(Vs @ np.diag([1, -1, 1]))])
    shared = Transfer(**kw, constraints=Constraints(still=True))
    own = Transfer(**kw, constraints=Constraints(still=True))
    own.share_order = False
    X = shared.transfer_many(poses)
    np.testing.assert_allclose(X, own.transfer_many(poses), rtol=0, atol=1e-9)
    for pose, result in zip(poses, X, strict=True):
        still = np.flatnonzero(shared.still_vertices(pose))
        fixed = Transfer(**kw, constraints=Constraints(fixed=still)).transfer(pose)
        np.testing.assert_allclose(result, fixed, rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    "constraints, match",
    [
        (Constraints(follow=[[0, 10**6]]), r"follow\[0\]: target vertex 1000000 is out of range"),
        (Constraints(fixed=[-1]), r"fixed\[0\]: target vertex -1 is out of range"),
        (Constraints(follow=[[0, 5]], fixed=[5]), "target vertex 5 is constrained twice"),
    ],
)
def test_bad_constraints_are_refused(constraints, match):
    V, F = icosphere(1)
    with pytest.raises(ConfigError, match=match):
        Transfer(V_source=V, F_source=F, V_target=V, F_target=F,
                 pairs=np.stack([np.arange(len(F))] * 2, 1), markers=identity_markers(V, 5),
                 constraints=constraints)


# --------------------------------------------------------------------------------------
# Odd but valid meshes, through correspond and transfer on files: degenerate and sliver
# triangles, duplicated faces, non-manifold and boundary edges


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


# --------------------------------------------------------------------------------------
# The pair weights on real data (../shared/data)


@pytest.mark.data
@needs_data("sumner/markers-horse-camel.yml", "sumner/horse-poses/horse-10.obj")
def test_horse_onto_itself_re_meshed_is_closer_to_the_truth_weighted_by_area():
    # The horse's triangle areas span 400x (1st to 99th percentile): under "count" its
    # finely meshed parts outweigh its coarse ones. Measured RMS / max: 0.323 / 2.25 % with
    # count, 0.292 / 2.51 % with area (the worst vertex is worse; see docs/settings.md).
    if str(ROOT / "scripts") not in sys.path:
        sys.path.insert(0, str(ROOT / "scripts"))
    from horse_case import build_horse_case, truth_errors

    case = build_horse_case(DATA / "sumner", levels=0)
    corr = correspond(V_source=case.V_source, F_source=case.F_source, V_target=case.V_target,
                      F_target=case.F_target, markers=case.markers)
    errors = {
        weight: truth_errors(Transfer(
            V_source=case.V_source, F_source=case.F_source, V_target=case.V_target,
            F_target=case.F_target, pairs=corr.pairs, markers=corr.markers,
            similarity=corr.similarity, pair_weight=weight,
        ).transfer_many(case.source_poses), case)
        for weight in ("count", "area")
    }
    assert errors["count"]["rms_percent"] < 0.33
    assert errors["area"]["rms_percent"] < 0.95 * errors["count"]["rms_percent"]
    assert errors["area"]["max_percent"] < 3.0

import numpy as np
import pytest
from helpers import ROOT, bend, icosphere, needs_data, sphere_to_ellipsoid

from deftransfer import Settings, correspond, deformation
from deftransfer.closest_points import closest_point_surface, closest_valid_points
from deftransfer.correspondence import match_triangles
from deftransfer.errors import MeshError
from deftransfer.geometry import (
    bbox_diagonal,
    closest_points_on_triangles,
    face_normals,
    triangle_centroids,
    vertex_normals,
)
from deftransfer.io import read_config, read_obj


def brute_force_matches(Vs, Fs, Vt, Ft, max_distance):
    """Nearest compatible centroid within the cut-off, both ways, by comparing all pairs."""
    Cs, Ct = triangle_centroids(Vs, Fs), triangle_centroids(Vt, Ft)
    Ns, Nt = face_normals(Vs, Fs), face_normals(Vt, Ft)
    D = np.linalg.norm(Cs[:, None] - Ct[None], axis=2)
    ok = (Ns @ Nt.T > 0) & (D <= max_distance)
    D = np.where(ok, D, np.inf)
    pairs = set()
    for s in np.flatnonzero(ok.any(1)):
        pairs.add((s, int(np.argmin(D[s]))))
    for t in np.flatnonzero(ok.any(0)):
        pairs.add((int(np.argmin(D[:, t])), t))
    return pairs


@pytest.mark.parametrize("cut", [0.02, 0.1, 1.0])
def test_matching_equals_brute_force(rng, cut):
    Vs, Fs = icosphere(2)
    Vt, Ft = icosphere(3)
    Vs = bend(Vs, 0.6) + 0.02 * rng.standard_normal(Vs.shape)  # normals disagree in places
    Vt = Vt * [1.1, 0.9, 1.0]
    max_distance = cut * bbox_diagonal(Vt)
    got = match_triangles(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft,
                          max_distance=max_distance)
    assert {tuple(p) for p in got.tolist()} == brute_force_matches(Vs, Fs, Vt, Ft, max_distance)


def test_closest_valid_points_against_brute_force(rng):
    Vt, Ft = icosphere(3)
    Vt = Vt * [1.0, 1.4, 0.8]
    P = rng.standard_normal((300, 3)) * 0.8
    N = P / np.linalg.norm(P, axis=1, keepdims=True)
    N[::7] *= -1  # some points look inward: their valid points are on the far side
    C, ok = closest_valid_points(P, N, closest_point_surface(Vt, Ft))
    A, B, Cc = (Vt[Ft[:, k]] for k in range(3))
    normals = face_normals(Vt, Ft)
    exact = 0
    for i in range(len(P)):
        valid = normals @ N[i] > 0
        Q = closest_points_on_triangles(np.broadcast_to(P[i], (valid.sum(), 3)), A[valid],
                                        B[valid], Cc[valid])
        d = np.linalg.norm(Q - P[i], axis=1).min()
        assert ok[i]
        got = np.linalg.norm(C[i] - P[i])
        assert got >= d - 1e-12  # never closer than the truth: C is on a valid triangle
        exact += got <= d + 1e-12
    assert exact >= 0.95 * len(P)


def plain_closest_valid_points(P, N, V, F, *, neighbours=16, groups=None, point_groups=None):
    """The search's definition, one point at a time: of the ``neighbours`` triangles with
    the nearest centroids (then, while none is valid, four times as many, up to 1024; of
    the point's own group only, when there are groups), the valid one whose exact closest
    point is nearest, the nearer centroid's of equals."""
    centroids, normals = triangle_centroids(V, F), face_normals(V, F)
    C, ok = P.copy(), np.zeros(len(P), bool)
    for i in range(len(P)):
        pool = np.arange(len(F))
        k = min(neighbours, len(F))
        while True:
            order = np.argsort(np.linalg.norm(centroids[pool] - P[i], axis=1), kind="stable")
            near = pool[order[:k]]
            valid = near[normals[near] @ N[i] > 0]
            if groups is not None:
                valid = valid[groups[valid] == point_groups[i]]
            if len(valid) or k >= min(len(pool), 1024):
                break
            if groups is not None:  # look further among the point's own group only
                pool = np.flatnonzero(groups == point_groups[i])
            k = min(4 * k, len(pool))
        if len(valid):
            Q = closest_points_on_triangles(np.broadcast_to(P[i], (len(valid), 3)),
                                            *(V[F[valid, c]] for c in range(3)))
            C[i], ok[i] = Q[np.argmin(np.linalg.norm(Q - P[i], axis=1))], True
    return C, ok


@pytest.mark.parametrize("grouped", [False, True])
def test_closest_valid_points_equal_the_plain_search(rng, grouped):
    """The pruned search (candidates in the order of their distance bounds) finds what
    testing every candidate finds: near the surface, where many bounds are close to the
    answer, and further off, with normals that leave few or no valid candidates nearby."""
    V, F = icosphere(3)
    V = bend(V * [1.0, 1.4, 0.8], 0.4)
    normals = vertex_normals(V, F)
    near = V + rng.normal(scale=0.02, size=V.shape)
    far = rng.standard_normal((200, 3)) * 0.9
    P = np.vstack([near, far])
    N = np.vstack([normals, far / np.linalg.norm(far, axis=1, keepdims=True)])
    N[::5] *= -1  # looking inward: the valid points are on the far side
    groups = (triangle_centroids(V, F)[:, 0] > 0).astype(np.int64) if grouped else None
    point_groups = rng.integers(0, 2, len(P)) if grouped else None
    C, ok = closest_valid_points(P, N, closest_point_surface(V, F, groups),
                                 groups=point_groups)
    C_plain, ok_plain = plain_closest_valid_points(P, N, V, F, groups=groups,
                                                   point_groups=point_groups)
    np.testing.assert_array_equal(ok, ok_plain)
    assert ok.mean() > 0.9
    np.testing.assert_allclose(C, C_plain, rtol=0, atol=1e-14)


def test_correspondence_of_a_mesh_with_itself_is_the_identity():
    V, F = icosphere(2)
    markers = np.stack([np.arange(0, 162, 20)] * 2, axis=1)
    corr = correspond(V_source=V, F_source=F, V_target=V, F_target=F, markers=markers)
    assert np.abs(corr.V_source_deformed - V).max() < 1e-10
    assert {tuple(p) for p in corr.pairs.tolist()} == {(i, i) for i in range(len(F))}
    assert len(corr.stats["iterations"]) == len(Settings().w_closest) - 1


def test_deformed_source_reaches_the_target():
    Vs, Fs = icosphere(2)
    Vt, Ft = icosphere(3)
    Vt = Vt * [1.5, 0.8, 1.0]
    markers = np.array([[0, 0], [1, 1], [2, 2], [3, 3], [4, 4], [5, 5]])
    corr = correspond(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers)
    # Every deformed source vertex ends up on the ellipsoid (to a fraction of an edge).
    Vd = corr.V_source_deformed
    r = np.linalg.norm(Vd / [1.5, 0.8, 1.0], axis=1)
    assert np.abs(r - 1).max() < 0.02
    assert corr.stats["iterations"][-1]["mean_distance"] < 1e-3


@pytest.mark.parametrize("closest_point", ["surface", "vertex"])
@pytest.mark.parametrize("units", [1000.0, 0.001])
def test_changing_the_units_of_every_input_scales_the_correspondence(rng, units,
                                                                     closest_point):
    # While a source sliver (relative area 1e-5) took part in the deformation, the change
    # of units moved the deformed source by up to 2e-7 of the size.
    Vs, Fs, Vt, Ft, markers, _ = sphere_to_ellipsoid(rng, sliver=1e-5)
    settings = Settings(closest_point=closest_point)
    corr = correspond(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers,
                      settings=settings)
    corr_u = correspond(V_source=Vs * units, F_source=Fs, V_target=Vt * units, F_target=Ft,
                        markers=markers, settings=settings)
    np.testing.assert_array_equal(corr_u.pairs, corr.pairs)
    deformed = corr_u.V_source_deformed / units
    assert np.abs(deformed - corr.V_source_deformed).max() < 1e-9 * bbox_diagonal(Vt)
    assert corr_u.similarity.scale == pytest.approx(corr.similarity.scale, rel=1e-12)
    for got, expected in zip(corr_u.stats["iterations"], corr.stats["iterations"], strict=True):
        assert got["valid_fraction"] == expected["valid_fraction"]
        assert got["mean_distance"] == pytest.approx(expected["mean_distance"], rel=1e-9)


@pytest.mark.parametrize("role", ["source", "target"])
def test_a_mesh_of_zero_area_triangles_only_is_refused(role):
    """Once a bare ValueError from an empty KD-tree query."""
    flat = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]]), np.array([[0, 1, 2],
                                                                               [1, 2, 3]])
    good = icosphere(1)
    (Vs, Fs), (Vt, Ft) = (flat, good) if role == "source" else (good, flat)
    names = ("flat.obj", "t.obj") if role == "source" else ("s.obj", "flat.obj")
    with pytest.raises(MeshError, match=r"flat\.obj: every triangle has zero area"):
        correspond(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=[[0, 0]],
                   names=names)


def test_vertex_mode_uses_target_vertices():
    Vs, Fs = icosphere(2)
    Vt, Ft = icosphere(2)
    Vt = Vt * 1.3
    markers = np.stack([np.arange(0, 162, 30)] * 2, axis=1)
    corr = correspond(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers,
                      settings=Settings(closest_point="vertex"))
    np.testing.assert_allclose(corr.V_source_deformed, Vt, atol=1e-3)
    assert vertex_normals(corr.V_source_deformed, Fs).shape == Vs.shape


def warm_and_cold(Vs, Fs, Vt, Ft, markers):
    """The correspondence with and without warm-started PCG (SuperLU, which uses it)."""
    kw = dict(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers,
              settings=Settings(solver="splu"))
    return correspond(**kw, warm_start=True), correspond(**kw, warm_start=False)


def assert_same_correspondence(warm, cold, size):
    assert any(warm.stats["pcg_iterations"])  # some steps were solved by PCG
    assert not any(cold.stats["pcg_iterations"])
    np.testing.assert_array_equal(warm.pairs, cold.pairs)
    assert np.abs(warm.V_source_deformed - cold.V_source_deformed).max() < 1e-8 * size


def test_warm_started_pcg_gives_the_same_correspondence(rng):
    Vs, Fs, Vt, Ft, markers, _ = sphere_to_ellipsoid(rng)
    warm, cold = warm_and_cold(Vs, Fs, Vt, Ft, markers)
    assert_same_correspondence(warm, cold, bbox_diagonal(Vt))


def test_by_default_only_large_superlu_systems_are_warm_started(rng, monkeypatch):
    Vs, Fs, Vt, Ft, markers, _ = sphere_to_ellipsoid(rng)

    def pcg_steps():
        corr = correspond(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers,
                          settings=Settings(solver="splu"))
        return [i for i, n in enumerate(corr.stats["pcg_iterations"]) if n is not None]

    assert pcg_steps() == []  # a few hundred unknowns: below WARM_START_MIN_SIZE
    monkeypatch.setattr(deformation, "WARM_START_MIN_SIZE", 0)
    assert pcg_steps() == [5, 6, 7]  # from the w_C = 1000 factorisation on
    monkeypatch.setattr(deformation, "WARM_START_BACKENDS", ("splu-metis",))
    assert pcg_steps() == []


@pytest.mark.data
@needs_data("sumner/markers-horse-camel.yml", "sumner/camel-poses/camel-reference.obj")
def test_warm_started_pcg_gives_the_pairs_of_a_direct_solve_on_horse_camel(horse_camel_corr):
    # The direct solve is the session's shared one (conftest), of the default backend: every
    # backend gives SuperLU's result (test_transfer, test_linalg). (Cat -> lion, also
    # warm-started, adds nothing.)
    case = horse_camel_corr
    warm = correspond(V_source=case.horse.V, F_source=case.horse.F, V_target=case.camel.V,
                      F_target=case.camel.F, markers=case.config.markers,
                      settings=Settings(solver="splu"), warm_start=True)
    assert_same_correspondence(warm, case.corr, bbox_diagonal(case.camel.V))


@pytest.mark.data  # (as before: the slow warm-start comparisons are all marked data)
def test_warm_started_pcg_gives_the_same_pairs_on_the_demo():
    config = read_config(ROOT / "deftransfer" / "demo" / "demo.yaml")
    s, t = read_obj(config.source_reference), read_obj(config.target_reference)
    warm, cold = warm_and_cold(s.V, s.F, t.V, t.F, config.markers)
    assert_same_correspondence(warm, cold, bbox_diagonal(t.V))

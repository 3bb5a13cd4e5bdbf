import numpy as np
import pytest
from helpers import bend, cylinder, icosphere, random_rotation

from deftransfer.geometry import (
    bbox_diagonal,
    closest_points_on_triangles,
    deformation_gradients,
    degenerate_triangles,
    face_normals,
    frame_columns,
    frame_inverses,
    lengths,
    triangle_adjacency,
    triangle_frames,
    vertex_components,
    vertex_normals,
)


def test_similarity_gives_gradients_equal_to_it(sphere, rng):
    V, F = sphere
    for _ in range(5):
        A = rng.uniform(0.1, 10) * random_rotation(rng)
        t = rng.standard_normal(3)
        T = deformation_gradients(V @ A.T + t, F, frame_inverses(V, F))
        assert np.abs(T - A).max() < 1e-10 * np.abs(A).max()


def test_general_affine_map_is_not_reproduced(sphere, rng):
    # The sqrt-scaled normal makes frames exact for similarities only (STYLE.md).
    V, F = sphere
    A = np.diag([1.0, 2.0, 3.0])
    T = deformation_gradients(V @ A.T, F, frame_inverses(V, F))
    assert np.abs(T - A).max() > 0.1


def test_frame_fourth_vertex_is_sqrt_scaled_normal():
    V = np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0]])
    F = np.array([[0, 1, 2]])
    frame = triangle_frames(V, F)[0]
    np.testing.assert_allclose(frame[:, 2], [0, 0, 2.0])  # n = (0,0,4), |n|^0.5 = 2


def test_frame_columns_of_many_poses_are_each_poses_frames_bit_for_bit(rng):
    V, F = icosphere(2)
    F = np.vstack([F, [[0, 0, 1]], [[0, 1, 1]]])  # degenerate: zero fourth column
    poses = np.stack([bend(V, a) @ random_rotation(rng).T for a in (0.1, 0.5, 0.9, 1.3, 2.0)])
    E = frame_columns(np.ascontiguousarray(poses.transpose(1, 2, 0)), F)  # (m, 3, 3, P)
    for p, pose in enumerate(poses):
        np.testing.assert_array_equal(E[..., p].transpose(0, 2, 1), triangle_frames(pose, F))
    assert (E[-2:, 2] == 0).all()
    # Bit for bit what np.cross and np.linalg.norm give (the frames before batching).
    a, b, c = (poses[2][F[:-2, i]] for i in range(3))
    n = np.cross(b - a, c - a)
    want = np.stack([b - a, c - a, n / np.sqrt(np.linalg.norm(n, axis=1, keepdims=True))], 2)
    np.testing.assert_array_equal(triangle_frames(poses[2], F[:-2]), want)
    # The columns of a few poses are those of each pose alone, in any company.
    np.testing.assert_array_equal(
        frame_columns(np.ascontiguousarray(poses[1:3].transpose(1, 2, 0)), F), E[..., 1:3])


def test_lengths_are_numpys_norms_bit_for_bit(rng):
    D = rng.standard_normal((4, 500, 3)) * 10.0 ** rng.integers(-8, 8, (4, 500, 1))
    np.testing.assert_array_equal(lengths(D), np.linalg.norm(D, axis=-1))
    np.testing.assert_array_equal(lengths(D[1]), np.linalg.norm(D[1], axis=1))


def test_adjacency_lists_nonmanifold_pairs_once():
    # Three triangles on one edge (0, 1), plus a duplicate of the first, reversed.
    F = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4], [2, 1, 0]])
    P = triangle_adjacency(F)
    assert {tuple(p) for p in P} == {(0, 1), (0, 2), (1, 2), (0, 3), (1, 3), (2, 3)}
    assert len(P) == 6


def test_adjacency_of_closed_sphere(sphere):
    _, F = sphere
    P = triangle_adjacency(F)
    assert len(P) == 3 * len(F) // 2
    assert np.bincount(P.ravel(), minlength=len(F)).tolist() == [3] * len(F)


def test_closest_points_match_brute_force(rng):
    A, B, C = (rng.standard_normal((500, 3)) for _ in range(3))
    P = rng.standard_normal((500, 3)) * 2
    Q = closest_points_on_triangles(P, A, B, C)
    # Brute force over a dense barycentric grid: Q must be at least as close.
    u, v = np.meshgrid(np.linspace(0, 1, 61), np.linspace(0, 1, 61))
    keep = u + v <= 1
    u, v = u[keep], v[keep]
    grid = A[:, None] + (B - A)[:, None] * u[None, :, None] + (C - A)[:, None] * v[None, :, None]
    brute = np.linalg.norm(grid - P[:, None], axis=2).min(axis=1)
    mine = np.linalg.norm(Q - P, axis=1)
    assert (mine <= brute + 1e-12).all()
    assert np.abs(mine - brute).max() < 0.05
    # Q lies in the triangle: barycentric coordinates within [0, 1].
    n = np.cross(B - A, C - A)
    for w, (X, Y) in enumerate([(B, C), (C, A), (A, B)]):
        sub = np.einsum("ij,ij->i", np.cross(Y - X, Q - X), n)
        assert (sub >= -1e-9 * np.einsum("ij,ij->i", n, n)).all(), w


def test_closest_point_of_point_on_triangle_is_itself(rng):
    A, B, C = (rng.standard_normal((100, 3)) for _ in range(3))
    w = rng.dirichlet([1, 1, 1], 100)
    P = w[:, [0]] * A + w[:, [1]] * B + w[:, [2]] * C
    np.testing.assert_allclose(closest_points_on_triangles(P, A, B, C), P, atol=1e-12)


def test_degenerate_triangles_found_and_scale_free():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]])
    F = np.array([[0, 1, 2], [0, 1, 3], [0, 0, 3]])
    for s in (1e-6, 1.0, 1e6):
        assert degenerate_triangles(V * s, F).tolist() == [True, False, True]
    inv = frame_inverses(V, F)
    assert np.isfinite(inv).all()


def test_vertex_normals_point_outward(sphere):
    V, F = sphere
    N = vertex_normals(V, F)
    assert (np.einsum("ij,ij->i", N, V) > 0.99).all()
    assert np.allclose(np.linalg.norm(face_normals(V, F), axis=1), 1)


def test_vertex_normals_are_area_weighted_and_zero_off_the_surface():
    # Vertex 0 is in a triangle of area 2 facing +z and one of area 1/2 facing +x.
    V = np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0], [0, 1, 0], [0, 0, 1], [5, 5, 5]])
    F = np.array([[0, 1, 2], [0, 3, 4]])
    sums = vertex_normals(V, F, unit=False)
    np.testing.assert_allclose(sums[0], [1, 0, 4])  # twice each area along each normal
    np.testing.assert_allclose(vertex_normals(V, F)[0], np.array([1, 0, 4]) / np.sqrt(17))
    assert vertex_normals(V, F)[5].tolist() == [0, 0, 0]  # in no triangle


def test_vertex_normals_of_triangles_as_polygons_are_the_same_bits(sphere, rng):
    # The glb writer (vertices) and the OBJ writer (a file's corners) share one sum.
    V, F = sphere
    V = V + 0.01 * rng.standard_normal(V.shape)
    m = len(F)
    corners = vertex_normals(V, F, polygon_sizes=np.full(m, 3), polygon_of_triangle=np.arange(m),
                             corner_vertex=F.ravel(), n=len(V))
    np.testing.assert_array_equal(corners, vertex_normals(V, F))


def test_corner_normals_keep_a_flat_face_flat():
    # A bent strip of two quads: one normal record per quad (flat) or per vertex (smooth).
    V = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 1], [2, 1, 1]])
    quads = np.array([[0, 1, 2, 3], [1, 4, 5, 2]])
    F = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2]])
    layout = {"polygon_sizes": np.array([4, 4]), "polygon_of_triangle": np.array([0, 0, 1, 1])}
    flat = vertex_normals(V, F, corner_vertex=np.repeat([0, 1], 4), n=2, **layout)
    np.testing.assert_allclose(flat, [[0, 0, 1], np.array([-1, 0, 1]) / np.sqrt(2)])
    smooth = vertex_normals(V, F, corner_vertex=quads.ravel(), n=len(V), **layout)
    np.testing.assert_allclose(smooth[[0, 4]], flat)
    # Where they meet, by area: (0, 0, 2) from the first, (-2, 0, 2) from the second.
    np.testing.assert_allclose(smooth[1], np.array([-1, 0, 2]) / np.sqrt(5))
    # A corner without a record (-1) adds nothing.
    none = vertex_normals(V, F, corner_vertex=np.full(8, -1), n=2, **layout)
    assert none.tolist() == [[0, 0, 0], [0, 0, 0]]


def test_polygon_normals_need_their_corners():
    V, F = np.eye(3), np.array([[0, 1, 2]])
    with pytest.raises(ValueError, match="polygon_sizes needs polygon_of_triangle and "
                       "corner_vertex"):
        vertex_normals(V, F, polygon_sizes=np.array([3]))


def test_components_and_bbox():
    V1, F1 = icosphere(1)
    V2, F2 = cylinder()
    V = np.vstack([V1, V2 + 5, [[9, 9, 9]]])
    F = np.vstack([F1, F2 + len(V1)])
    count, labels = vertex_components(len(V), F)
    assert count == 3
    assert len(set(labels[: len(V1)])) == 1 and labels[0] != labels[len(V1)]
    assert bbox_diagonal(np.array([[0.0, 0, 0], [1, 2, 2]])) == pytest.approx(3.0)

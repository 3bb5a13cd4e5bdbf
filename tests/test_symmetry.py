"""The plane of mirror symmetry, for the picker's mirror helper."""

from __future__ import annotations

import numpy as np
from helpers import DATA, icosphere, needs_data, random_rotation

from deftransfer.io import read_obj
from deftransfer.symmetry import mirror_symmetry


def half_and_mirror(rng):
    """A lumpy point set made symmetric in the plane x = 0, then moved rigidly."""
    V, _ = icosphere(3)
    V = V * [1.0, 0.7, 1.8] + 0.08 * rng.standard_normal(V.shape)
    half = V[V[:, 0] > 0.05]
    on_plane = V[np.abs(V[:, 0]) < 0.05] * [0, 1, 1]
    P = np.vstack([half, half * [-1, 1, 1], on_plane])
    return P, len(half), len(on_plane)


def test_a_moved_mirror_image_is_found_exactly(rng):
    P, h, k = half_and_mirror(rng)
    R, t = random_rotation(rng), rng.standard_normal(3)
    s = mirror_symmetry(P @ R.T + t)
    assert s is not None and s.error < 1e-9
    assert abs(abs(s.normal @ R[:, 0]) - 1) < 1e-9
    np.testing.assert_array_equal(s.mirror[:h], np.arange(h, 2 * h))
    np.testing.assert_array_equal(s.mirror[h:2 * h], np.arange(h))
    np.testing.assert_array_equal(s.mirror[2 * h:], np.arange(2 * h, 2 * h + k))
    np.testing.assert_allclose(s.reflect(P[:h] @ R.T + t), P[h:2 * h] @ R.T + t, atol=1e-9)


def test_no_plane_for_an_asymmetric_shape(rng):
    V = rng.standard_normal((500, 3)) * [1, 2, 3]
    V[:, 0] += 0.6 * V[:, 1] ** 2 - 0.4 * V[:, 2] * V[:, 1]  # bend every plane away
    V[:, 1] += 0.5 * V[:, 2] ** 2
    assert mirror_symmetry(V) is None


@needs_data("lowpoly/dog/dog_reference.obj", "sumner/horse-poses/horse-reference.obj")
def test_the_characters_planes_are_found():
    for name in ("lowpoly/dog/dog_reference.obj", "sumner/horse-poses/horse-reference.obj"):
        V = read_obj(DATA / name).V
        s = mirror_symmetry(V)
        assert s is not None and s.error < 0.003, name
        # The plane splits the character into two halves of about equal size.
        side = (V - s.point) @ s.normal
        assert 0.4 < (side > 0).mean() < 0.6, name


def test_good_enough_finds_the_plane_the_full_search_finds(rng):
    P, h, k = half_and_mirror(rng)
    R, t = random_rotation(rng), rng.standard_normal(3)
    full = mirror_symmetry(P @ R.T + t)
    fast = mirror_symmetry(P @ R.T + t, good_enough=0.005)
    assert abs(fast.normal @ full.normal) > 1 - 1e-12
    np.testing.assert_array_equal(fast.mirror, full.mirror)


def test_mirrored_pairs_are_the_new_images_of_the_pairs():
    from deftransfer.symmetry import mirrored_pairs

    V, _ = icosphere(2)
    V[:, 1:] += [0.3, 0.2] * V[:, 1:] ** 2  # the plane x = 0 only
    s = mirror_symmetry(V)
    assert np.abs(s.normal).round(6).tolist() == [1.0, 0.0, 0.0]
    # The icosahedron's corners: 1 mirrors 0, 4 is on the plane, 10 mirrors 8.
    M = np.array([[0, 0], [1, 1], [4, 4], [8, 8]])
    assert mirrored_pairs(M, s, s).tolist() == [[10, 10]]
    assert mirrored_pairs(M[[3, 3]], s, s).tolist() == [[10, 10]]  # images once

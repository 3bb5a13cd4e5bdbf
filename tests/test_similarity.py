"""The rest-pose similarity fit (Umeyama) and its algebra."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import random_rotation
from scipy.spatial.transform import Rotation

from deftransfer.errors import MarkerError
from deftransfer.similarity import Similarity, fit_similarity, similarity_residuals


def _random_similarity(rng) -> Similarity:
    return Similarity(float(rng.uniform(0.01, 100)), random_rotation(rng), rng.normal(size=3) * 50)


def test_fit_recovers_an_exact_similarity(rng):
    P = rng.normal(size=(20, 3))
    truth = _random_similarity(rng)
    fit = fit_similarity(P, truth.apply(P))
    assert fit.scale == pytest.approx(truth.scale, rel=1e-12)
    np.testing.assert_allclose(fit.rotation, truth.rotation, atol=1e-12)
    np.testing.assert_allclose(fit.apply(P), truth.apply(P), atol=1e-9 * truth.scale)
    assert np.linalg.det(fit.rotation) == pytest.approx(1.0)


def test_fit_is_least_squares_and_proper_for_mirrored_points(rng):
    P = rng.normal(size=(30, 3))
    mirrored = P * [-1, 1, 1]  # no rotation reproduces a reflection
    fit = fit_similarity(P, mirrored)
    assert np.linalg.det(fit.rotation) == pytest.approx(1.0)
    best = (similarity_residuals(fit, P, mirrored) ** 2).sum()
    for _ in range(20):  # nearby similarities (rotations included) are no better
        turn = Rotation.from_rotvec(rng.normal(size=3) * 0.05).as_matrix()
        other = Similarity(fit.scale * rng.uniform(0.9, 1.1), turn @ fit.rotation,
                           fit.translation + rng.normal(size=3) * 0.1)
        assert (similarity_residuals(other, P, mirrored) ** 2).sum() >= best


def test_coplanar_markers_fit(rng):
    P = np.c_[rng.normal(size=(10, 2)), np.zeros(10)]
    truth = _random_similarity(rng)
    np.testing.assert_allclose(fit_similarity(P, truth.apply(P)).rotation, truth.rotation,
                               atol=1e-10)


@pytest.mark.parametrize(
    "P, match",
    [
        (np.array([[0.0, 0, 0], [1, 0, 0]]), "2 marker"),
        (np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 1e-6, 0]]), "one line"),
        (np.zeros((5, 3)), "all at one spot, so the scale is undetermined"),
    ],
)
def test_degenerate_markers_are_refused(P, match):
    with pytest.raises(MarkerError, match=match):
        fit_similarity(P, P + 1)


def test_inverse_and_composition(rng):
    a, b = _random_similarity(rng), _random_similarity(rng)
    X = rng.normal(size=(7, 3))
    np.testing.assert_allclose(a.inverse().apply(a.apply(X)), X, atol=1e-9)
    np.testing.assert_allclose(a.then(b).apply(X), b.apply(a.apply(X)), rtol=1e-12, atol=1e-9)
    c = Similarity.from_dict(a.to_dict())
    np.testing.assert_array_equal(c.apply(X), a.apply(X))


def test_angle_and_summary():
    quarter = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    sim = Similarity(1.7, quarter, np.zeros(3))
    assert sim.angle_degrees == pytest.approx(90.0)
    assert sim.summary() == "scale 1.7, rotation 90.0 deg"


def test_fit_without_rotation_fits_scale_and_translation_only(rng):
    P = rng.normal(size=(6, 3))
    turn = Rotation.from_rotvec([0, 0, np.radians(10)]).as_matrix()
    fit = fit_similarity(P, Similarity(2.5, turn, [1.0, 2, 3]).apply(P), rotation=False)
    np.testing.assert_array_equal(fit.rotation, np.eye(3))
    plain = fit_similarity(P, 2.5 * P + [1.0, 2, 3], rotation=False)
    assert plain.scale == pytest.approx(2.5) and fit.scale < 2.5
    np.testing.assert_allclose(plain.translation, [1.0, 2, 3], atol=1e-12)
    # Two markers fix a scale and a translation (not a rotation).
    fit_similarity(P[:2], P[:2] * 3, rotation=False)
    half_turn = Similarity(1.0, np.diag([-1.0, -1, 1])).apply(P)
    with pytest.raises(MarkerError, match="do not face the same way: use rotation 'markers'"):
        fit_similarity(P, half_turn, rotation=False)

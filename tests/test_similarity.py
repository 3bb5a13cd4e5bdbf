"""The rest-pose similarity fit (Umeyama) and its algebra."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import DATA, ROOT, random_rotation
from scipy.spatial.transform import Rotation

from deftransfer.errors import ConfigError, MarkerError
from deftransfer.io import read_config, read_obj
from deftransfer.settings import Settings
from deftransfer.similarity import (
    AXIS_ROTATIONS,
    AXIS_SNAP_DEGREES,
    Similarity,
    axis_rotation,
    fit_similarity,
    fit_with_rotation,
    rest_similarity,
    rotation_angle,
    rotation_axis,
    rotation_text,
    similarity_residuals,
)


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
    assert sim.summary() == "scale 1.7, rotation 90.0 deg about z"
    assert rotation_text(np.eye(3)) == "0.0 deg"
    assert rotation_text(axis_rotation("y-90")) == "90.0 deg about -y"
    assert rotation_text(axis_rotation("x90,y90")) == "120.0 deg about (0.58, 0.58, -0.58)"


@pytest.mark.parametrize("turns", ["x180", "y180", "x90,y180", "z180,x90", "x37,y-20"])
def test_rotation_axis_and_angle_give_the_rotation_back(turns):
    R = axis_rotation(turns)
    angle, axis = np.radians(rotation_angle(R)), rotation_axis(R)
    np.testing.assert_allclose(Rotation.from_rotvec(angle * axis).as_matrix(), R, atol=1e-12)


def test_axis_rotations_are_the_24_proper_signed_permutations():
    A = AXIS_ROTATIONS
    assert len(A) == 24 and len({a.tobytes() for a in A}) == 24
    np.testing.assert_allclose(np.linalg.det(A), 1.0)
    np.testing.assert_array_equal(np.abs(A).sum(axis=1), 1.0)


def test_axis_rotation_text_turns_in_the_order_written():
    x90, y180 = axis_rotation("x90"), axis_rotation("y180")
    np.testing.assert_array_equal(axis_rotation("x90,y180"), y180 @ x90)
    np.testing.assert_array_equal(x90 @ [0.0, 1, 0], [0, 0, 1])  # right-handed: y -> z
    np.testing.assert_allclose(axis_rotation("z30"),
                               Rotation.from_euler("z", 30, degrees=True).as_matrix(),
                               atol=1e-15)
    for bad in ("x", "w90", "x90;y90", "", "90x"):
        with pytest.raises(ConfigError, match="turns about axes such as 'x90'"):
            axis_rotation(bad)


def _tilted_markers(rng, turn: np.ndarray, tilt_degrees: float):
    """Marker points and their image by ``turn`` after a tilt of ``tilt_degrees``."""
    P = rng.normal(size=(12, 3))
    tilt = Rotation.from_rotvec(np.radians(tilt_degrees) * np.array([0.6, 0.0, 0.8])).as_matrix()
    return P, Similarity(1.7, turn @ tilt, [3.0, -2, 1]).apply(P)


@pytest.mark.parametrize("turn", ["x90", "y180", "x-90,z90"])
def test_auto_snaps_a_fit_near_an_axis_rotation_to_it_exactly(rng, turn):
    P, Q = _tilted_markers(rng, axis_rotation(turn), 0.8 * AXIS_SNAP_DEGREES)
    rest = rest_similarity(P, Q)
    assert rest.choice == "axis-aligned"
    np.testing.assert_array_equal(rest.similarity.rotation, axis_rotation(turn))
    assert rest.moved_degrees == pytest.approx(0.8 * AXIS_SNAP_DEGREES)
    # Scale and translation are the best ones for that rotation.
    best = fit_with_rotation(P, Q, axis_rotation(turn))
    assert rest.similarity.scale == best.scale
    assert rest.summary().endswith(
        f"(axis-aligned; the markers' fit {fit_similarity(P, Q).angle_degrees:.1f} deg)")


def test_auto_keeps_a_fit_far_from_every_axis_rotation(rng):
    P, Q = _tilted_markers(rng, axis_rotation("x90"), 1.2 * AXIS_SNAP_DEGREES)
    rest = rest_similarity(P, Q)
    assert rest.choice == "fit" and rest.moved_degrees == 0
    np.testing.assert_array_equal(rest.similarity.rotation, fit_similarity(P, Q).rotation)
    assert rest.summary().endswith("(the markers' fit; no axis-aligned rotation near it)")


def test_markers_none_and_given_rotations(rng):
    P, Q = _tilted_markers(rng, np.eye(3), 5.0)
    markers = rest_similarity(P, Q, rotation="markers")
    assert markers.choice == "fit" and markers.summary().endswith("(the markers' fit)")
    none = rest_similarity(P, Q, rotation="none")
    np.testing.assert_array_equal(none.similarity.rotation, np.eye(3))
    assert none.summary().endswith("(none; the markers' fit 5.0 deg)")
    given = rest_similarity(P, Q @ axis_rotation("x90").T, rotation="x90")
    np.testing.assert_array_equal(given.similarity.rotation, axis_rotation("x90"))
    assert "(given as x90; the markers' fit" in given.summary()


def test_fit_with_rotation_fits_scale_and_translation_only(rng):
    P = rng.normal(size=(6, 3))
    turn = Rotation.from_rotvec([0, 0, np.radians(10)]).as_matrix()
    fit = fit_with_rotation(P, Similarity(2.5, turn, [1.0, 2, 3]).apply(P), np.eye(3))
    np.testing.assert_array_equal(fit.rotation, np.eye(3))
    plain = fit_with_rotation(P, 2.5 * P + [1.0, 2, 3], np.eye(3))
    assert plain.scale == pytest.approx(2.5) and fit.scale < 2.5
    np.testing.assert_allclose(plain.translation, [1.0, 2, 3], atol=1e-12)
    # Two markers fix a scale and a translation (not a rotation), with none or a given one.
    rest_similarity(P[:2], P[:2] * 3, rotation="none")
    assert rest_similarity(P[:2], P[:2] * 3, rotation="y90").fit is None
    with pytest.raises(MarkerError, match="at least 3 markers"):
        rest_similarity(P[:2], P[:2] * 3)
    half_turn = Similarity(1.0, np.diag([-1.0, -1, 1])).apply(P)
    with pytest.raises(MarkerError, match="do not face the same way: use rotation 'auto'"):
        rest_similarity(P, half_turn, rotation="none")


#: Every pair in the repository whose characters were modelled in one frame, and the
#: angle of the markers' rotation fit, a difference of proportions only.
SAME_FRAME = [("sumner/markers-horse-camel.yml", 8.37), ("sumner/markers-cat-lion.yml", 1.38),
              ("lowpoly/markers-cat-dog.yml", 12.25), ("demo", 18.48)]


@pytest.mark.data
@pytest.mark.parametrize("config, fit_degrees", SAME_FRAME)
def test_same_frame_pairs_are_not_tilted_by_default(config, fit_degrees):
    path = ROOT / "deftransfer" / "demo" / "demo.yaml" if config == "demo" else DATA / config
    if not path.is_file():
        pytest.skip(f"{path} not found (the reference data in ../shared/data)")
    job = read_config(path)
    P = read_obj(job.source_reference).V[job.markers[:, 0]]
    Q = read_obj(job.target_reference).V[job.markers[:, 1]]
    rest = rest_similarity(P, Q, rotation=Settings().rotation)
    assert rest.choice == "axis-aligned"
    assert rest.fit.angle_degrees == pytest.approx(fit_degrees, abs=0.01)
    none = rest_similarity(P, Q, rotation="none").similarity
    # Exactly the similarity of rotation none: every later step is then the same.
    np.testing.assert_array_equal(rest.similarity.rotation, np.eye(3))
    assert rest.similarity.scale == none.scale
    np.testing.assert_array_equal(rest.similarity.translation, none.translation)

"""Rigid and still pieces (deftransfer.rigid): a small synthetic head, a sphere face with
a separate eyeball and a separate tooth, onto another identity of it."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from helpers import bend, icosphere, random_rotation, run_cli

from deftransfer.errors import ConfigError
from deftransfer.mesh import Parts
from deftransfer.rigid import MovingFits, rigid_fits
from deftransfer.settings import Constraints
from deftransfer.similarity import Similarity
from deftransfer.transfer import Transfer


def turn(axis: str, degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def head():
    """Face (a sphere), eyeball (a small sphere in front of it), tooth (a small flattened
    sphere below it): three pieces, named as three parts."""
    Vf, Ff = icosphere(2)
    Ve, Fe = icosphere(1, 0.2)
    Vt, Ft = icosphere(1, 0.12)
    Ve = Ve + [0.3, 0.4, 1.05]
    Vt = Vt * [1, 1.4, 0.7] + [0.0, -0.5, 1.0]
    V = np.vstack([Vf, Ve, Vt])
    F = np.vstack([Ff, Fe + len(Vf), Ft + len(Vf) + len(Ve)])
    parts = Parts(("face", "eye", "tooth"),
                  np.repeat([0, 1, 2], [len(Ff), len(Fe), len(Ft)]))
    pieces = {"face": np.arange(len(Vf)), "eye": len(Vf) + np.arange(len(Ve)),
              "tooth": len(Vf) + len(Ve) + np.arange(len(Vt))}
    return V, F, parts, pieces


def poses_of(V, pieces):
    """0: the face bends, the eye turns 15 degrees about its centre, the tooth rides a jaw
    turn, a little unevenly (as a sculpted blendshape does: 0.3 % of its size); 1: only the
    face bends (eye and tooth still)."""
    eye, tooth, face = pieces["eye"], pieces["tooth"], pieces["face"]
    turned = V.copy()
    turned[face] = bend(V[face], 0.4)
    c = V[eye].mean(axis=0)
    turned[eye] = (V[eye] - c) @ turn("y", 15).T + c
    pivot = np.array([0.0, 0.2, -0.2])
    turned[tooth] = (V[tooth] - pivot) @ turn("x", 20).T + pivot
    turned[tooth, 1] += 0.0008 * np.sin(40 * V[tooth, 0])
    bent = V.copy()
    bent[face] = bend(V[face], 0.4)
    return np.stack([turned, bent])


def other_identity(V, pieces, rng):
    """The same topology, another shape: every piece stretched on its own (so the
    correspondence pairs parts that are not similar copies)."""
    out = V * [1.2, 0.9, 1.0]
    out[pieces["eye"]] = (V[pieces["eye"]] - V[pieces["eye"]].mean(0)) * 1.1 \
        + out[pieces["eye"]].mean(0)
    out[pieces["tooth"]] = (V[pieces["tooth"]] - V[pieces["tooth"]].mean(0)) * [1.3, 0.8, 1] \
        + out[pieces["tooth"]].mean(0)
    return out + 0.002 * rng.standard_normal(V.shape)


def transferred(V_s, F, V_t, poses, markers, **kwargs):
    pairs = np.c_[np.arange(len(F)), np.arange(len(F))]
    solver = Transfer(V_source=V_s, F_source=F, V_target=V_t, F_target=F, pairs=pairs,
                      markers=markers, **kwargs)
    return solver, solver.transfer_many(poses)


def residual_and_turn(V_rest, V_pose):
    W = sp.csr_matrix(np.ones((1, len(V_rest))))
    fit = rigid_fits(W, V_rest, V_pose[None], precise=True)
    return fit.residual[0, 0] / fit.radius[0], fit.rotation[0, 0]


@pytest.fixture
def case(rng):
    V, F, parts, pieces = head()
    markers = np.c_[[0, 5, 17, 30], [0, 5, 17, 30]]
    return V, F, parts, pieces, other_identity(V, pieces, rng), markers


def test_rigid_fits_find_a_turn_exactly_and_measure_a_bend(rng):
    V, _ = icosphere(1)
    R = random_rotation(rng)
    W = sp.csr_matrix(np.ones((1, len(V))))
    poses = np.stack([V @ R.T + 3.0, bend(V, 0.8)])
    fits = rigid_fits(W, V, poses)
    precise = rigid_fits(W, V, poses, precise=True)
    assert np.allclose(fits.rotation[0, 0], R, atol=1e-12)
    assert precise.residual[0, 0] < 1e-12 and fits.residual[0, 0] < 1e-7
    assert fits.residual[1, 0] > 0.05
    assert np.isclose(fits.residual[1, 0], precise.residual[1, 0], rtol=1e-9)
    assert np.allclose(fits.centroid_pose[0, 0], V.mean(0) + 3.0)



def kabsch(A, B):
    """The reference: one group's least-squares rigid motion, from its points' SVD."""
    a, b = A.mean(0), B.mean(0)
    U, _, Vt = np.linalg.svd((A - a).T @ (B - b))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, a, b, np.sqrt((((A - a) @ R.T - (B - b)) ** 2).sum(1).mean())


def test_moving_fits_are_each_groups_kabsch_and_each_poses_own(case, rng):
    """The fits summed from the rest and the vertices a pose moves are each group's own
    Kabsch fit, for overlapping groups and poses that leave some of them still; and each
    pose's fits are the same, bit for bit, in any batch."""
    V, _, _, pieces, _, _ = case
    groups = [pieces["face"], pieces["eye"], np.r_[pieces["eye"], pieces["tooth"]]]
    W = sp.csr_matrix((np.ones(sum(map(len, groups))),
                       (np.repeat(np.arange(3), [len(g) for g in groups]),
                        np.concatenate(groups))), shape=(3, len(V)))
    poses = np.r_[poses_of(V, pieces), (V + 1e-3 * rng.standard_normal(V.shape))[None]]
    moving = MovingFits(W, V)
    fits, precise = moving.fits(poses), moving.fits(poses, precise=True)
    assert not (poses[1][pieces["eye"]] - V[pieces["eye"]]).any()  # pose 1: the eye still
    for p, pose in enumerate(poses):
        for g, members in enumerate(groups):
            R, a, b, residual = kabsch(V[members], pose[members])
            np.testing.assert_allclose(fits.rotation[p, g], R, atol=1e-9)
            np.testing.assert_allclose(fits.centroid_rest[g], a, atol=1e-12)
            np.testing.assert_allclose(fits.centroid_pose[p, g], b, atol=1e-12)
            assert abs(precise.residual[p, g] - residual) < 1e-12
            assert abs(fits.residual[p, g] - residual) < 1e-7
            A, B = V[members], pose[members]
            assert np.isclose(fits.radius[g], np.sqrt(((A - a) ** 2).sum(1).mean()), rtol=1e-12)
            assert np.isclose(fits.displacement[p, g], np.sqrt(((B - A) ** 2).sum(1).mean()),
                              rtol=1e-12, atol=1e-15)
    alone = moving.fits(poses[2:])
    np.testing.assert_array_equal(alone.rotation[0], fits.rotation[2])
    np.testing.assert_array_equal(alone.residual[0], fits.residual[2])


@pytest.mark.parametrize("move", ["none", "source", "target", "both"])
def test_a_rigid_part_stays_rigid_with_the_sources_turn_under_any_similarity(case, rng, move):
    V, F, parts, pieces, V_t, markers = case
    poses = poses_of(V, pieces)
    V_s = V
    if move in ("source", "both"):
        S = Similarity(2.5, random_rotation(rng), rng.standard_normal(3))
        V_s, poses = S.apply(V), S.apply(poses)
    if move in ("target", "both"):
        V_t = Similarity(0.3, random_rotation(rng), rng.standard_normal(3)).apply(V_t)
    solver, X = transferred(V_s, F, V_t, poses, markers, source_parts=parts,
                            target_parts=parts)
    sim = solver.similarity.rotation
    for name in ("eye", "tooth"):
        idx = pieces[name]
        deviation, R_t = residual_and_turn(V_t[idx], X[0, idx])
        _, R_s = residual_and_turn(V_s[idx], poses[0, idx])
        assert deviation < 1e-9, name
        assert np.allclose(R_t, sim @ R_s @ sim.T, atol=1e-9), name
    assert solver.piece_reports[0].rigid == {"eye": 1, "tooth": 1}
    assert solver.piece_reports[1].still == {"eye": 1, "tooth": 1}


def test_not_rigid_leaves_the_tooth_to_the_plain_transfer_which_bends_it(case):
    V, F, parts, pieces, V_t, markers = case
    poses = poses_of(V, pieces)
    solver, X = transferred(V, F, V_t, poses, markers,
                            constraints=Constraints(not_rigid=("tooth",)), source_parts=parts)
    deviation, _ = residual_and_turn(V_t[pieces["tooth"]], X[0, pieces["tooth"]])
    source, _ = residual_and_turn(V[pieces["tooth"]], poses[0, pieces["tooth"]])
    assert 1e-3 < source < 0.02 and deviation > source / 3
    assert solver.piece_reports[0].rigid == {"eye": 1}


def test_a_part_the_pose_leaves_still_does_not_move_at_all(case):
    V, F, parts, pieces, V_t, markers = case
    _, X = transferred(V, F, V_t, poses_of(V, pieces), markers)
    for name in ("eye", "tooth"):
        assert np.array_equal(X[1, pieces[name]], V_t[pieces[name]])


def test_rigid_forces_a_bent_part_rigid_and_names_are_checked(case):
    V, F, parts, pieces, V_t, markers = case
    poses = poses_of(V, pieces)
    poses[0, pieces["tooth"]] = bend(V[pieces["tooth"]], 1.0)
    solver, X = transferred(V, F, V_t, poses, markers, source_parts=parts,
                            constraints=Constraints(rigid=("tooth",)))
    assert residual_and_turn(V_t[pieces["tooth"]], X[0, pieces["tooth"]])[0] < 1e-9
    assert solver.piece_reports[0].rigid == {"eye": 1, "tooth": 1}  # the source's names
    with pytest.raises(ConfigError, match=r"rigid: no part is named 'teeth' \(the meshes' "
                       r"parts: eye, face, tooth\)"):
        transferred(V, F, V_t, poses, markers, source_parts=parts,
                    constraints=Constraints(rigid=("teeth",)))
    with pytest.raises(ConfigError, match="'eye' is both rigid and not_rigid"):
        Transfer(V_source=V, F_source=F, V_target=V_t, F_target=F,
                 pairs=np.c_[np.arange(len(F)), np.arange(len(F))], markers=markers,
                 source_parts=parts, constraints=Constraints(rigid=("eye",), not_rigid=("eye",)))


def test_a_target_piece_without_a_counterpart_rides_its_surface_rigidly(case):
    """A hat on the target that the source does not have: no pair covers it; it follows
    the face under it, moved rigidly, and nothing else changes."""
    V, F, parts, pieces, V_t, markers = case
    Vh, Fh = icosphere(1, 0.15)
    hat = Vh + V_t[pieces["face"]][np.argmax(V_t[pieces["face"], 1])] + [0, 0.16, 0]
    V_hat = np.vstack([V_t, hat])
    F_hat = np.vstack([F, Fh + len(V_t)])
    poses = poses_of(V, pieces)
    pairs = np.c_[np.arange(len(F)), np.arange(len(F))]
    kwargs = dict(V_source=V, F_source=F, pairs=pairs, markers=markers)
    X = Transfer(V_target=V_t, F_target=F, **kwargs).transfer_many(poses)
    solver = Transfer(V_target=V_hat, F_target=F_hat, **kwargs)
    X_hat = solver.transfer_many(poses)
    assert np.allclose(X_hat[:, :len(V_t)], X, atol=1e-9)
    top = np.argmax(V_t[pieces["face"], 1])
    deviation, _ = residual_and_turn(hat, X_hat[0, len(V_t):])
    assert deviation < 1e-9
    # It went where the top of the head went.
    moved = X_hat[0, len(V_t):].mean(0) - hat.mean(0)
    assert np.linalg.norm(moved - (X[0, top] - V_t[top])) < 0.1 * np.linalg.norm(moved)
    assert solver.piece_reports[0].carried == {"piece 3": 1}  # no names on either side


def test_pieces_the_source_moves_by_one_motion_move_as_one(case):
    """An iris and its sclera, a jaw's teeth: the eye and the tooth turned together about
    one pivot stay rigid together on the target, not just each on its own."""
    V, F, parts, pieces, V_t, markers = case
    both = np.r_[pieces["eye"], pieces["tooth"]]
    pose = V.copy()
    pivot = V[both].mean(axis=0) + [0.0, 0.3, -0.4]
    pose[both] = (V[both] - pivot) @ turn("x", 12).T + pivot
    _, X = transferred(V, F, V_t, pose[None], markers, source_parts=parts)
    assert residual_and_turn(V_t[both], X[0, both])[0] < 1e-9


def test_a_rigid_flag_naming_no_part_is_a_one_line_error(job, tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = run_cli(["correspond", str(job / "src.obj"), str(job / "tgt.obj"),
                            str(job / "markers.yml"), "--out", str(out), "--no-html", "-q"],
                           capsys)
    assert code == 0, err
    code, _, err = run_cli(["transfer", "--poses", str(job / "poses" / "p1.obj"), "--out",
                            str(out), "--no-html", "-q", "--rigid", "teeth"], capsys)
    assert code == 2 and err.strip().count("\n") == 0
    assert "constraints rigid: no part is named 'teeth' (the meshes' parts: none" in err

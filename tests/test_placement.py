"""Where each connected part of the target goes (deftransfer.placement), through
correspond and transfer on files: several parts in source and target, a target cut in
two with markers on both parts or one, and vertices in no triangle."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import MARKERS, bend, cylinder, icosphere, random_rotation, rel_error, transfer_files

from deftransfer.similarity import rest_similarity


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

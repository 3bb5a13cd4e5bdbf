"""ARKit's names and the template's shapes under them."""

import json

import numpy as np
import pytest
from helpers import DATA, needs_data

from deftransfer.arkit import ARKIT_FROM_ICT, ARKIT_NAMES, arkit_shapes


def test_the_arkit_set_is_52_names_and_each_ict_shape_makes_exactly_one():
    assert len(ARKIT_NAMES) == len(set(ARKIT_NAMES)) == 52 == len(ARKIT_FROM_ICT)
    used = [p for parts in ARKIT_FROM_ICT.values() for p in parts]
    assert len(used) == len(set(used)) == 53
    assert [n for n, parts in ARKIT_FROM_ICT.items() if not parts] == ["tongueOut"]
    assert ARKIT_FROM_ICT["mouthSmileLeft"] == ("mouthSmile_L",)
    assert ARKIT_FROM_ICT["jawLeft"] == ("jawLeft",)
    assert ARKIT_FROM_ICT["cheekPuff"] == ("cheekPuff_L", "cheekPuff_R")


@needs_data("ict-head/vertex_indices.json")
def test_the_mapping_covers_the_ict_models_53_expressions():
    names = json.loads((DATA / "ict-head" / "vertex_indices.json").read_text())["expressions"]
    assert sorted(p for parts in ARKIT_FROM_ICT.values() for p in parts) == sorted(names)


def test_halves_are_summed_and_a_shape_with_a_missing_half_is_missing():
    rng = np.random.default_rng(0)
    L, R, J = (rng.normal(size=(5, 3)) for _ in range(3))
    s = arkit_shapes({"browInnerUp_L": L, "browInnerUp_R": R, "cheekPuff_L": J,
                      "jawOpen": J}, derived={"browInnerUp_R": "mirrored from browInnerUp_L"})
    assert s.names == ("browInnerUp", "jawOpen")
    assert np.array_equal(s.offsets[0], L + R)
    assert "cheekPuff" in s.missing and "tongueOut" in s.missing and len(s.missing) == 50
    assert s.derived == {"browInnerUp": "browInnerUp_R mirrored from browInnerUp_L"}


def test_ict_names_keep_the_halves():
    z = np.zeros((2, 3))
    s = arkit_shapes({"eyeBlink_L": z, "jawOpen": z}, names="ict")
    assert s.names == ("eyeBlink_L", "jawOpen")
    assert len(s.missing) == 52 and "eyeBlink_R" in s.missing and s.missing[-1] == "tongueOut"
    with pytest.raises(ValueError, match="'arkit' or 'ict'"):
        arkit_shapes({}, names="mh")


def test_the_guided_order_asks_one_side_and_the_middle_and_the_mirror_gives_the_rest():
    """The template's 68 landmarks: its mirror map takes each to its counterpart landmark
    (the picker's mirror helper places the left from the right), and the guided order
    asks the right side and the middle (39) before the left (29), each in iBUG order."""
    from deftransfer.arkit import landmark_order
    from deftransfer.io.template import read_template
    from deftransfer.symmetry import mirror_symmetry

    head = read_template()
    L = head.landmarks
    mirror = mirror_symmetry(head.mesh.V).mirror
    counterpart = {int(v): k for k, v in enumerate(L)}
    to = [counterpart.get(int(mirror[v])) for v in L]
    assert None not in to and all(to[to[k]] == k for k in range(68))
    assert sum(to[k] == k for k in range(68)) == 10  # chin, nose bridge, lips' middles
    order = landmark_order(head.mesh.V, L)
    first, then = order[:39], order[39:]
    assert first == sorted(first) and then == sorted(then) and sorted(order) == list(range(68))
    assert all(head.mesh.V[L[k], 0] <= 1e-6 for k in first)
    assert all("left" in head.landmark_names[k] for k in then)
    assert sorted(to[k] for k in then) == [k for k in first if to[k] != k]


def test_one_wrong_pair_does_not_make_a_head_look_like_no_head():
    """The marker checks name the wrong pair; the head's misfit leaves it out (it was 28 %
    of the spread, over the 25 % of "no head", for one of the ICT identity's 68 pairs
    moved to a far vertex)."""
    from deftransfer.arkit import head_misfit
    from deftransfer.io.template import read_template
    from deftransfer.settings import TEMPLATE_HEAD_MISFIT

    template = read_template()
    P = template.mesh.V[template.landmarks]
    Q = 2 * P + 1
    Q[10] = Q[40] + np.ptp(Q, axis=0)
    assert head_misfit(P, Q) < 1e-9 < TEMPLATE_HEAD_MISFIT
    rng = np.random.default_rng(0)  # the wrong pair left out, not the misfit of all
    Q += 0.2 * np.ptp(Q, axis=0) * rng.normal(size=Q.shape)
    assert head_misfit(P, Q) > TEMPLATE_HEAD_MISFIT

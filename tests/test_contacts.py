"""Contacts (deftransfer.contacts): a slit that the source pose closes closes on a target
whose slit is twice as wide."""

from __future__ import annotations

import numpy as np
import pytest

from deftransfer import contacts as module
from deftransfer.errors import DeftransferWarning
from deftransfer.geometry import surface_size, vertex_components
from deftransfer.pieces import PairedMeshes
from deftransfer.settings import (
    CONTACT_DISTANCE,
    CONTACT_GAP_RATIO,
    CONTACT_MIN_WIDTH,
    Constraints,
)
from deftransfer.transfer import Transfer

ROWS, COLS, SLIT_ROW, SLIT_COLS = 12, 25, 5, (6, 18)


def slit_sheet(opening: float):
    """A sheet of ROWS x COLS vertices, spacing 0.1, with a slit between rows SLIT_ROW and
    SLIT_ROW + 1 over SLIT_COLS (no triangles there): its width is ``opening``, the rows
    above it are moved up by ``opening - 0.1``. A gentle wave in z keeps it curved."""
    x, y = np.meshgrid(np.arange(COLS) * 0.1, np.arange(ROWS) * 0.1)
    y = y + np.where(np.arange(ROWS)[:, None] > SLIT_ROW, opening - 0.1, 0.0)
    V = np.c_[x.ravel(), y.ravel(), 0.2 * np.sin(x.ravel() * 1.2)]
    F = []
    for r in range(ROWS - 1):
        for c in range(COLS - 1):
            if r == SLIT_ROW and SLIT_COLS[0] <= c < SLIT_COLS[1]:
                continue
            a, b, d, e = r * COLS + c, r * COLS + c + 1, (r + 1) * COLS + c, (r + 1) * COLS + c + 1
            F += [[a, b, e], [a, e, d]]
    return V, np.array(F)


def closing_pose(V: np.ndarray, opening: float) -> np.ndarray:
    """The upper lip of the slit comes down onto the lower one in the middle, the rows
    above follow less and less (a lid closing)."""
    pose = V.copy()
    col = np.arange(len(V)) % COLS
    row = np.arange(len(V)) // COLS
    mid = (SLIT_COLS[0] + SLIT_COLS[1] - 1) / 2
    bump = np.clip(1.6 - ((col - mid) / ((SLIT_COLS[1] - SLIT_COLS[0]) / 2)) ** 2, 0, 1)
    fade = np.clip(1 - (row - SLIT_ROW - 1) / 4, 0, 1) * (row > SLIT_ROW)
    pose[:, 1] -= opening * bump * fade
    return pose


@pytest.fixture
def slit():
    V_s, F = slit_sheet(0.1)
    V_t, _ = slit_sheet(0.2)
    pairs = np.c_[np.arange(len(F)), np.arange(len(F))]
    corners = [0, COLS - 1, (ROWS - 1) * COLS, ROWS * COLS - 1]
    kw = dict(V_source=V_s, F_source=F, V_target=V_t, F_target=F, pairs=pairs,
              markers=np.c_[corners, corners])
    middle = SLIT_ROW * COLS + np.arange(SLIT_COLS[0] + 3, SLIT_COLS[1] - 2)
    return kw, closing_pose(V_s, 0.1), middle


def gaps(X: np.ndarray, middle: np.ndarray) -> np.ndarray:
    return np.linalg.norm(X[middle] - X[middle + COLS], axis=1)


def test_a_contact_closes_on_a_target_whose_opening_is_twice_as_wide(slit):
    kw, pose, middle = slit
    source_gap = gaps(pose, middle).max()
    assert source_gap < 1e-12  # the source closes its slit in the middle
    plain = Transfer(**kw).transfer(pose)  # off unless set (on for blendshapes)
    assert gaps(plain, middle).min() > 0.05  # by its gradients alone the target stays open
    solver = Transfer(**kw, constraints=Constraints(contacts=True))
    X = solver.transfer(pose)
    # It meets with the source's remaining gap (the target's frame is the source's here).
    assert gaps(X, middle).max() <= source_gap + 1e-9
    report = solver.contact_reports[0]
    assert report.count >= len(middle) and (report.closed == 1).all()
    # Nothing but the slit's neighbourhood changes much; the rest pose stays the rest pose.
    np.testing.assert_allclose(solver.transfer(kw["V_source"]), kw["V_target"], atol=1e-9)
    assert solver.contact_reports[1].count == 0


def test_a_contact_that_would_fold_a_triangle_closes_what_it_can_with_a_warning(slit):
    """The target's lower lip, held in place, reaches over its upper one in the middle:
    meeting it would pull the upper lip's edge past its next row, turning over the
    triangles between."""
    kw, pose, middle = slit
    V_t = kw["V_target"].copy()
    V_t[middle, 1] += 0.45  # the lower edge above the upper lip's second row
    lower = SLIT_ROW * COLS + np.arange(COLS)
    solver = Transfer(**{**kw, "V_target": V_t},
                      constraints=Constraints(fixed=np.r_[lower, lower - COLS], contacts=True))
    with pytest.warns(DeftransferWarning, match=r"pose 1: a contact closes only \d+ % of the "
                      r"way on the target \(at target vertices \d+ and \d+\): closing it "
                      "fully would fold a triangle"):
        solver.transfer(pose)
    closed = solver.contact_reports[0].closed
    assert 0.5 < closed.min() < 1


def test_detection_finds_the_pairs_a_search_over_every_vertex_pair_finds(slit, monkeypatch):
    """Only ends that move by half the least closing are searched around, among the
    pieces they are in: the pairs are those of the rule applied to every pair of
    vertices (spacing off), each vertex with its nearest partner, ties to the lower
    index. A still piece listed first lies on the lower lip, where the upper one closes:
    its vertices are near enough and were wide enough apart, but of another piece."""
    kw, pose, _ = slit
    monkeypatch.setattr(module, "CONTACT_SPACING", 0.0)
    lip = SLIT_ROW * COLS + np.arange(SLIT_COLS[0] + 4, SLIT_COLS[0] + 7)
    extra = kw["V_source"][np.r_[lip, lip - COLS]] + [0, 0, 1e-4]  # a strip of 2 x 3
    V = np.r_[extra, kw["V_source"]]
    F = np.r_[[[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]], kw["F_source"] + len(extra)]
    pose = np.r_[extra, pose]
    s = surface_size(V, F)
    same = np.c_[np.arange(len(F)), np.arange(len(F))]
    contacts = module.Contacts(PairedMeshes(V, F, V, F, same), size_source=s,
                               still_tolerance=1e-6 * s)
    gap = np.linalg.norm(pose[:, None] - pose[None], axis=2)
    width = np.linalg.norm(V[:, None] - V[None], axis=2)
    moved = np.linalg.norm(pose - V, axis=1) > 1e-6 * s
    near = ((gap <= CONTACT_DISTANCE * s) & (gap <= CONTACT_GAP_RATIO * width)
            & (width >= CONTACT_MIN_WIDTH * s) & (moved[:, None] | moved[None]))
    assert near[: len(extra)].any()  # the still piece would be in contact but for the piece
    _, piece = vertex_components(len(V), F)
    ok = near & (piece[:, None] == piece[None])
    cost = np.where(ok, gap, np.inf)
    ends = np.flatnonzero(ok.any(axis=1))
    nearest = np.argmin(cost[ends], axis=1)  # the first of equal gaps: the lower index
    expected = np.unique(np.sort(np.c_[ends, nearest], axis=1), axis=0)
    assert len(expected) >= 10  # the slit's middle closes
    np.testing.assert_array_equal(contacts.detect(pose), expected)

"""Contacts: where a source pose brings two places of its surface together (the lids in
a blink, the lips in mouthClose), the target's counterparts meet too.

The transfer carries deformation gradients, not positions, so a gap the source closes
closes on the target only as far as the target's own proportions let the gradients
carry it: a target eye opened wider than the source's stays open by the difference.
So contacts are detected from the source pose and imposed on the solve exactly.

* **Detection** (:meth:`Contacts.detect`): source vertices of one piece that the pose
  brings within :data:`~deftransfer.settings.CONTACT_DISTANCE` of the source's size of
  each other, having been at least :data:`~deftransfer.settings.CONTACT_MIN_WIDTH`
  apart at rest, with the gap shrunk to at most
  :data:`~deftransfer.settings.CONTACT_GAP_RATIO` of its rest width (each vertex with
  its nearest such partner).
* **Counterparts**: each source vertex's target vertex is the one in most of the
  target triangles paired with the source vertex's triangles (on one topology, the
  vertex itself); a pair is kept when both ends lie in one target piece.
* **Constraint**: ``x_a - x_b = s R (p_i - p_j)``, the source's remaining gap in the
  target's frame, for the k pairs ``C x = d``. The solve's factorisation is kept: with
  ``Z = Q^-1 C^T`` (k back-substitutions) the constrained solution is
  ``x0 + Z (C Z)^-1 (d - C x0)``, a Schur complement on the k pairs (paper Sec. 4's
  least squares, with Lagrange multipliers for the contacts).
* **Folds**: if closing fully would turn a triangle over (its normal against the
  unconstrained solution's), the correction is scaled to the largest fraction that
  folds none, and the transfer warns with the pose and place.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp

from .geometry import face_normals, lengths
from .pieces import PairedMeshes
from .settings import CONTACT_DISTANCE, CONTACT_GAP_RATIO, CONTACT_MIN_WIDTH, CONTACT_SPACING

#: Bisection steps for the fraction of a contact correction that folds no triangle.
FOLD_STEPS = 12


@dataclasses.dataclass(frozen=True)
class ContactReport:
    """The contacts of one pose: target vertex pairs ``(a, b)`` made to meet, and for
    each the fraction of the way it was closed (1: fully; less where a triangle would
    fold). Pairs the solve closes by itself are not among them."""

    pairs: np.ndarray
    closed: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))

    @property
    def count(self) -> int:
        return len(self.pairs)


class Contacts:
    """Contact detection on the source and its counterparts on the target.

    Parameters
    ----------
    meshes : PairedMeshes
        The source and target references and their kept pairs.
    size_source : float
        The source's size (:func:`deftransfer.geometry.surface_size`).
    still_tolerance : float
        Source vertices moving less than this (absolute) take no part.
    """

    def __init__(self, meshes: PairedMeshes, *, size_source: float,
                 still_tolerance: float) -> None:
        V_source, F_source, F_target = meshes.V_source, meshes.F_source, meshes.F_target
        pairs = meshes.pairs
        self.V_source, self.F_target = V_source, F_target
        n_s, n_t = len(V_source), len(meshes.V_target)
        self._size = size_source
        self._still = still_tolerance
        _, self._s_piece = meshes.source_components
        _, self._t_piece = meshes.target_components
        m_s = len(F_source)
        vt_s = sp.csr_matrix((np.ones(3 * m_s), (F_source.ravel(), np.repeat(np.arange(m_s), 3))),
                             shape=(n_s, m_s))
        paired = sp.csr_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                               shape=(m_s, len(F_target)))
        self._to_target_triangles = (vt_s @ paired).tocsr()  # (n_s, m_t) counts
        m_t = len(F_target)
        self._target_corners = sp.csr_matrix(
            (np.ones(3 * m_t), (np.repeat(np.arange(m_t), 3), F_target.ravel())),
            shape=(m_t, n_t))

    def detect(self, pose: np.ndarray, distance: np.ndarray | None = None) -> np.ndarray:
        """Source vertex pairs ``(i, j)`` the pose brings into contact: (k, 2).

        ``distance`` (n_s,) is each vertex's distance from its rest position, when the
        caller has it (``np.linalg.norm(pose - V_source, axis=1)``).
        """
        # A pair closes by at least (1 - CONTACT_GAP_RATIO) of a rest width of at least
        # CONTACT_MIN_WIDTH, so one of its ends moves by half that or more (a lid may
        # close onto one that stays): only those ends are searched around (the ICT head's
        # 26.7k vertices: a fifth of them, and 4-10x fewer candidate pairs, most of them
        # neighbours at rest), and only among the pieces they are in (a pair is of one
        # piece: a look moves an eyeball, 770 of the 26.7k). The trees are built for one
        # search: unbalanced and without shrunk nodes (half the time to build and search
        # here, the same pairs).
        reach = max(self._still, (1 - CONTACT_GAP_RATIO) * CONTACT_MIN_WIDTH * self._size / 2)
        if distance is None:
            distance = lengths(pose - self.V_source)
        moving = np.flatnonzero(distance > reach)
        if not len(moving):
            return np.zeros((0, 2), np.int64)
        from scipy.spatial import cKDTree  # here: a transfer without contacts needs none

        touched = np.zeros(self._s_piece.max() + 1, bool)
        touched[self._s_piece[moving]] = True
        others = touched[self._s_piece]
        others[moving] = False
        radius = CONTACT_DISTANCE * self._size
        others = _near(pose, moving, np.flatnonzero(others), radius)
        # The moving ends among themselves once each (no pair twice, none with itself: a
        # third of the candidates), then with the others of their pieces near them.
        quick = dict(balanced_tree=False, compact_nodes=False)
        tree = cKDTree(pose[moving], **quick)
        both = tree.query_pairs(radius, output_type="ndarray")
        i, j = moving[both[:, 0]], moving[both[:, 1]]
        if len(others):
            close = tree.sparse_distance_matrix(cKDTree(pose[others], **quick), radius,
                                                output_type="ndarray")
            i, j = np.r_[i, moving[close["i"]]], np.r_[j, others[close["j"]]]
        # Most candidates are neighbours at rest: the width goes first, and the rest of
        # the rule only over the few that are wide enough.
        width = lengths(self.V_source[i] - self.V_source[j])
        wide = np.flatnonzero(width >= CONTACT_MIN_WIDTH * self._size)
        i, j, width = i[wide], j[wide], width[wide]
        gap = lengths(pose[i] - pose[j])
        keep = (gap <= CONTACT_GAP_RATIO * width) & (self._s_piece[i] == self._s_piece[j])
        i, j, gap = i[keep], j[keep], gap[keep]
        if not len(i):
            return np.zeros((0, 2), np.int64)
        # Each vertex with its nearest partner only (ties to the lower index, whatever
        # order the search found them in).
        ends = np.r_[i, j]
        partner = np.r_[j, i]
        order = np.lexsort((partner, np.r_[gap, gap], ends))
        first = np.r_[True, ends[order][1:] != ends[order][:-1]]
        chosen, at = np.unique(np.sort(np.c_[ends[order][first], partner[order][first]], axis=1),
                               axis=0, return_index=True)
        return chosen[_spaced(pose[chosen].mean(axis=1), np.r_[gap, gap][order][first][at],
                              CONTACT_SPACING * self._size)]

    def counterparts(self, source_pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                               sp.csr_matrix, sp.csr_matrix]:
        """The target counterparts of source vertex pairs ``(i, j)`` (k, 2).

        Each source vertex's counterpart is the target vertex in most of the target
        triangles paired with its triangles (on one topology, the vertex itself; a mean
        of them would lie inside a lid, off its margin). Returns the pairs kept (both
        ends in one target piece, and distinct): their vertices (k', 2), which source
        pairs they are (k',), and the ends as weights ``W_a``, ``W_b`` (k', n_t) on the
        target's vertices (the constraint takes any weights).
        """
        n_t = self._target_corners.shape[1]
        empty = sp.csr_matrix((0, n_t))
        if not len(source_pairs):
            return np.zeros((0, 2), np.int64), np.zeros(0, np.int64), empty, empty
        ends, at = np.unique(source_pairs, return_inverse=True)
        weights = (self._to_target_triangles[ends] @ self._target_corners).tocsr()
        # The argmax of each sparse row (the first of equal weights in the row's order).
        heaviest = np.full(len(ends), -1)
        row = np.repeat(np.arange(len(ends)), np.diff(weights.indptr))
        order = np.lexsort((np.arange(len(row)), -weights.data, row))
        first = order[np.r_[True, row[order][1:] != row[order][:-1]]] if len(row) else order
        heaviest[row[first]] = weights.indices[first]
        at = at.reshape(-1, 2)
        a, b = heaviest[at[:, 0]], heaviest[at[:, 1]]
        ok = (a >= 0) & (b >= 0) & (a != b)
        ok[ok] &= self._t_piece[a[ok]] == self._t_piece[b[ok]]
        which = np.flatnonzero(ok)
        k = len(which)
        one = np.ones(k)
        return (np.c_[a[which], b[which]], which,
                sp.csr_matrix((one, (np.arange(k), a[which])), shape=(k, n_t)),
                sp.csr_matrix((one, (np.arange(k), b[which])), shape=(k, n_t)))


#: Cells per side, at most, of the grid :func:`_near` marks the moving vertices in.
NEAR_CELLS = 64


def _near(points: np.ndarray, centres: np.ndarray, candidates: np.ndarray,
          radius: float) -> np.ndarray:
    """The ``candidates`` (indices into ``points``) that may lie within ``radius`` of a
    point ``centres``: in a cell of a grid over the centres' bounding box grown by the
    radius (cells of at least the radius) next to one a centre is in. A superset
    of those within the radius (most of a head's still vertices are far from a blink),
    so the search among them finds the same pairs."""
    near = points[centres]
    lo, hi = near.min(axis=0) - radius, near.max(axis=0) + radius
    # A hair over the radius: two points the radius apart are in cells at most one apart.
    cell = max(radius * (1 + 1e-9), (hi - lo).max() / NEAR_CELLS)
    dims = (np.floor((hi - lo) / cell) + 1).astype(np.int64)
    occupied = np.zeros(tuple(dims), bool)
    occupied[tuple(np.floor((near - lo) / cell).astype(np.int64).T)] = True
    for axis in range(3):  # grown by one cell each way (a cube grows axis by axis)
        grown = occupied.copy()
        ahead, behind = [slice(None)] * 3, [slice(None)] * 3
        ahead[axis], behind[axis] = slice(1, None), slice(None, -1)
        grown[tuple(ahead)] |= occupied[tuple(behind)]
        grown[tuple(behind)] |= occupied[tuple(ahead)]
        occupied = grown
    where = np.floor((points[candidates] - lo) / cell)
    keep = ((where >= 0) & (where < dims)).all(axis=1)
    keep[keep] = occupied[tuple(where[keep].astype(np.int64).T)]
    return candidates[keep]


def _spaced(points: np.ndarray, gap: np.ndarray, spacing: float) -> np.ndarray:
    """Indices of a subset of ``points`` at least ``spacing`` apart, the closest contacts
    (smallest ``gap``) first: the constraints between them hold the rest closed."""
    from scipy.spatial import cKDTree

    tree = cKDTree(points)
    taken = np.zeros(len(points), bool)
    blocked = np.zeros(len(points), bool)
    for k in np.argsort(gap, kind="stable"):
        if not blocked[k]:
            taken[k] = True
            blocked[tree.query_ball_point(points[k], spacing)] = True
    return np.flatnonzero(taken)


def closed_contacts(X: np.ndarray, W_a: sp.csr_matrix, W_b: sp.csr_matrix, gaps: np.ndarray,
                    solve, F: np.ndarray, piece: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The solution ``X`` (n, 3) with ``(W_a - W_b) X = gaps`` (k, 3), through the
    factorisation's ``solve(B)`` (``Q^-1 B`` for B (n, k) with the known unknowns held:
    zero rows there), and the fraction of its correction each pair's piece took (k,): 1,
    or less where the whole of it would fold one of the piece's triangles ``F`` (pieces
    decouple, so each is scaled on its own; a pair's piece is its heaviest vertex's).
    """
    C = (W_a - W_b).tocsr()
    Z = solve(C.T.toarray())
    lam = np.linalg.lstsq(C @ Z, gaps - C @ X, rcond=1e-12)[0]
    out = X.copy()
    closed = np.ones(C.shape[0])
    of_pair = piece[np.asarray(abs(W_a).argmax(axis=1)).ravel()]
    tri_piece = piece[F[:, 0]]
    for g in np.unique(of_pair):
        cols = np.flatnonzero(of_pair == g)
        delta = Z[:, cols] @ lam[cols]
        Fg = F[tri_piece == g]
        before = face_normals(X, Fg, unit=False)

        def folds(t: float, Fg=Fg, before=before, delta=delta) -> bool:
            after = face_normals(X + t * delta, Fg, unit=False)
            return bool((np.einsum("ij,ij->i", before, after) < 0).any())

        t = 1.0
        if folds(1.0):
            lo, hi = 0.0, 1.0
            for _ in range(FOLD_STEPS):
                mid = (lo + hi) / 2
                lo, hi = (lo, mid) if folds(mid) else (mid, hi)
            t = lo
        members = piece == g
        out[members] += t * delta[members]
        closed[cols] = t
    return out, closed


#: :func:`contact_notes` names at most this many poses.
NOTED_POSES = 12


def contact_notes(reports: list[ContactReport], names: list[str] | tuple[str, ...]) -> list[str]:
    """A summary line naming the poses whose contacts the transfer closed, with how many
    target vertex pairs (at most :data:`NOTED_POSES` poses).

    Examples
    --------
    >>> contact_notes([ContactReport(np.zeros((24, 2), int), np.ones(24)),
    ...                ContactReport(np.zeros((0, 2), int))], ["eyeBlink_L", "smile"])
    ['contacts closed: eyeBlink_L (24 vertex pairs)']
    """
    said = [f"{name} ({report.count} vertex pairs"
            + ("" if report.closed.min() == 1 else
               f", {100 * report.closed.min():.0f} % of the way where it would fold") + ")"
            for name, report in zip(names, reports, strict=True) if report.count]
    if not said:
        return []
    more = len(said) - NOTED_POSES
    return ["contacts closed: " + ", ".join(said[:NOTED_POSES])
            + (f", and in {more} more poses" if more > 0 else "")]

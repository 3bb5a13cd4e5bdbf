"""The transfer's constraint sets and their factorisations.

Paper Sec. 6's vertex constraints are eliminated unknowns, so each set of known
target vertices is one factorisation of the transfer matrix's free block. A set that
is the same in every pose (``follow``, ``fixed`` and one anchor per connected part
that they leave free) keeps the one factorisation the transfer is built with;
``still`` makes a set per pose (the vertices a blendshape leaves at rest), and each new
set costs the numeric factorisation of its free block in the base factorisation's
order (:meth:`deftransfer.linalg.FixedSolver.ranks`: no ordering or analysis of its
own), a few of them kept.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import scipy.sparse as sp

from .linalg import FixedSolver, OrderedBlocks
from .settings import Constraints

#: Factorisations kept for pose-dependent constraint sets (``still``); each is one
#: factor of the target's system, so this bounds the memory they take.
SOLVER_CACHE = 4


class ConstraintSets:
    """Which target vertices are known in each pose, and the factorisation for each set.

    Parameters
    ----------
    M : (n_t, n_t) sparse matrix
        The transfer matrix (one coordinate's).
    constraints : Constraints
        Checked against both meshes.
    in_faces : (n_t,) bool array
        Target vertices in a kept triangle (the others take part in no equation).
    part : (n_t,) int array
        Connected part of every target vertex.
    anchor : (n_parts,) int array
        The vertex fixed in each part that nothing else holds (-1: a part without
        triangles).
    still_incidence : tuple of sparse matrices
        ``(source vertex incidence of the used source triangles, kept target triangles'
        pair incidence, target vertex-triangle incidence)`` and the covered mask, for
        :meth:`still`.
    size_source : float
    backend : str
    """

    def __init__(self, *, M: sp.csr_matrix, constraints: Constraints, in_faces: np.ndarray,
                 part: np.ndarray, anchor: np.ndarray, still_incidence: tuple,
                 size_source: float, backend: str) -> None:
        self.constraints = constraints
        self._M, self._in_faces, self._part, self._anchor = M, in_faces, part, anchor
        self._n_parts = len(anchor)
        self._src_incidence, self._pair_incidence, self._vt, self._covered = still_incidence
        self._size_source = size_source
        self._backend = backend
        n_t = len(in_faces)
        self.static = np.zeros(n_t, bool)  # held in every pose: follow and fixed
        self.static[constraints.follow[:, 1]] = True
        self.static[constraints.fixed] = True
        self._part_incidence = sp.csr_matrix(
            (np.ones(n_t), (part, np.arange(n_t))), shape=(self._n_parts, n_t))
        self.base_known, self.base_held = self.known(np.zeros((1, n_t), bool))
        #: The factorisation for the pose-independent constraints.
        self.base = FixedSolver(M, np.flatnonzero(self.base_known[0]), active=in_faces,
                                backend=backend, many_solves=True)
        self._cache: OrderedDict[bytes, FixedSolver] = OrderedDict()
        # The matrix in the base factorisation's order, when needed (False: the backend
        # does not tell its order).
        self._blocks: OrderedBlocks | bool | None = None
        #: Factorise the pose-dependent sets in the base factorisation's order (True), or
        #: each in an order of its own (False: the same results to round-off, twice the
        #: time; for checks and benchmarks).
        self.share_order = True
        #: Factorisations of the target's system so far (1, plus one per new `still` set).
        self.factorisations = 1

    def known(self, still: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Known target vertices of each pose, from its ``still`` ones (P, n_t): the
        constraints, the ``still`` vertices, and one anchor per part that none of them
        holds, as a (P, n_t) mask; and the (P, n_parts) mask of parts they hold."""
        held = (self.static | still) & self._in_faces
        held_part = (self._part_incidence @ held.T.astype(np.float64)).T > 0
        known = held.copy()
        pose, part = np.nonzero((self._anchor >= 0) & ~held_part)
        known[pose, self._anchor[part]] = True
        return known, held_part

    def per_pose(self, P: int, distance: np.ndarray | None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The distinct known sets of P poses whose source vertices are ``distance`` (P,
        n_s) from rest (needed only with a still tolerance), in the order of their first
        pose (G, n_t); each pose's set (P,); and the parts each pose's constraints hold
        (P, n_parts)."""
        tolerance = self.constraints.still_tolerance
        if tolerance is None:
            return (self.base_known, np.zeros(P, np.int64),
                    np.broadcast_to(self.base_held, (P, self._n_parts)))
        known, held_part = self.known(self.still(distance, tolerance))
        # Each set numbered at its first pose, by its bits (np.unique over the rows sorted
        # them: 7 ms a batch of 16 of the ICT head's shapes).
        sets: dict[bytes, int] = {}
        group = np.array([sets.setdefault(row.tobytes(), len(sets))
                          for row in np.packbits(known, axis=1)], np.int64)
        return known[np.unique(group, return_index=True)[1]], group, held_part

    def solver(self, known: np.ndarray) -> FixedSolver:
        """The factorisation for a known set: the base one, or one of a few recent ones."""
        if np.array_equal(known, self.base.known):
            return self.base
        key = known.tobytes()
        if key not in self._cache:
            # In the base factorisation's order: only the free block's numeric factorisation.
            if self._blocks is None and self.share_order:
                rank = self.base.ranks()
                self._blocks = False if rank is None else OrderedBlocks(self._M, rank,
                                                                        self._in_faces)
            blocks = self._blocks if self.share_order else None
            solver = FixedSolver(self._M, known, active=self._in_faces, backend=self._backend,
                                 many_solves=True, blocks=blocks or None)
            self._cache[key] = solver
            self.factorisations += solver.factor is not None  # none if nothing is free
            if len(self._cache) > SOLVER_CACHE:
                self._cache.popitem(last=False)
        self._cache.move_to_end(key)
        return self._cache[key]

    def still(self, distance: np.ndarray, tolerance: float) -> np.ndarray:
        """Target vertices at rest in each pose (P, n_t) bool, from its source vertices'
        ``distance`` (P, n_s) from rest (:func:`deftransfer.geometry.lengths` of ``pose -
        V_source``): a source vertex is still when it moves less than ``tolerance`` times
        the source's size; a target vertex when every triangle around it is matched, and
        only to source triangles whose vertices are all still. Counts through incidence
        matrices, so exact."""
        moving_v = distance > tolerance * self._size_source
        moving_s = self._src_incidence @ moving_v.T.astype(np.float64)
        bad_t = ((self._pair_incidence @ (moving_s > 0)) > 0) | ~self._covered[:, None]
        return ((self._vt @ bad_t.astype(np.float64)) == 0).T & self._in_faces

    def values(self, known: np.ndarray, motion: np.ndarray, V_target: np.ndarray) -> np.ndarray:
        """Positions of the known vertices, (P, len(known), 3) for the poses' ``motion``
        (P, n_s, 3): at rest, except ``follow`` targets, which move as their source
        vertices. (Anchors too start at rest; placement moves their parts.)"""
        values = np.repeat(V_target[known][None], len(motion), axis=0)
        follow = self.constraints.follow
        where = np.searchsorted(known, follow[:, 1])
        hit = (where < len(known)) & (known[np.minimum(where, len(known) - 1)] == follow[:, 1])
        values[:, where[hit]] += motion[:, follow[hit, 0]]
        return values

"""Deformation transfer: factor once, then every pose is a right-hand side.

Paper Sec. 4: minimise ``sum_j || S_{s_j} - T_{t_j} ||_F^2`` over the deformed
target vertices, where ``S`` are the source pose's deformation gradients and
``(s_j, t_j)`` the correspondence pairs. The matrix depends only on the target
and the pairs, so :class:`Transfer` builds and factorises it once; each pose
then costs one sparse product for the right-hand side and a back-substitution.
With ``pair_weight="area"`` each target triangle's terms weigh its area instead
of one per pair (:func:`triangle_weights`): the same factor-once system, other
weights in both its matrix and its right-hand side.

Source gradients are taken in the target's frame: the source and its poses are
first mapped by the rest-pose similarity ``x -> s R x + t`` fitted to the markers,
which turns a gradient ``S`` into ``R S R^T`` (the scale cancels) and a source
motion ``d`` into ``s R d``. So the result does not depend on how either mesh is
placed, oriented or scaled.
"""

from __future__ import annotations

import time
import warnings
from collections import OrderedDict

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .errors import ConfigError, CorrespondenceError, DeftransferWarning, quoted
from .geometry import (
    degenerate_triangles,
    face_normals,
    frame_columns,
    frame_inverses,
    relative_areas,
    surface_size,
    triangle_adjacency,
    vertex_adjacency,
    vertex_components,
)
from .linalg import Factor, FixedSolver
from .operators import frame_gradient_operator, gradient_operator, pair_laplacian
from .settings import DEGENERATE_AREA, PAIR_WEIGHTS, SLIVER_AREA, STILL_TOLERANCE, Constraints
from .similarity import Similarity, rest_similarity
from .validate import checked_constraints, checked_markers, checked_mesh, checked_poses

#: Factorisations kept for pose-dependent constraint sets (``still``); each is one
#: factor of the target's system, so this bounds the memory they take.
_SOLVER_CACHE = 4


class Transfer:
    """A factorised deformation-transfer solver for one source/target correspondence.

    Parameters
    ----------
    V_source : (n_s, 3) float array
        Source reference vertices.
    F_source : (m_s, 3) int array
    V_target : (n_t, 3) float array
        Target reference vertices.
    F_target : (m_t, 3) int array
    pairs : (k, 2) int array
        ``(source triangle, target triangle)`` correspondence pairs.
    markers : (j, 2) int array
        ``(source vertex, target vertex)`` markers; they place the result.
    similarity : Similarity, optional
        The rest-pose similarity from source to target (the correspondence's);
        fitted to the markers (``rotation: auto``) when not given.
    constraints : Constraints, optional
        Target vertices that follow source vertices, stay fixed, or stay at rest
        where the source does not move (paper Sec. 6's vertex constraints).
    solver : str
        A backend of :mod:`deftransfer.linalg`; ``"auto"`` picks one for many solves
        (scikit-sparse's CHOLMOD where installed, else cvxopt's).
    pair_weight : {"count", "area"}
        How each target triangle's term is weighted (:func:`triangle_weights`,
        :class:`deftransfer.settings.Settings`): once per pair, or by its area.

    Notes
    -----
    * Fourth vertices are eliminated exactly (see
      :func:`deftransfer.operators.gradient_operator`): the unknowns are the
      target's vertices only.
    * Target triangles that no pair covers take the deformation of their
      neighbours (:class:`HarmonicFill`).
    * Every triangle's pairs enter as one term, ``k_i || T_i - mean_i ||^2``, with
      ``k_i`` from :func:`triangle_weights`: the matrix and the right-hand side
      share one weighted operator.
    * The energy is invariant to translating each connected part of the target;
      that freedom is removed exactly by fixing one vertex per part that no
      constraint holds, and each such part is then placed where the source moved:
      its marker vertices move on average as ``s R`` times the source's marker
      motion. A part without markers follows the source triangles matched to it.
      The reference pose gives back the target reference exactly.
    * Constrained vertices are eliminated unknowns too. A constraint set that is
      the same for every pose (``follow``, ``fixed``) keeps the one factorisation;
      ``still`` changes the set per pose, and each new set costs a factorisation.
    * Everything that does not depend on the pose is built here, so the poses of a
      :meth:`transfer_many` call cost a few array operations and sparse products
      together and one back-substitution each; a pose's result is the same, bit for
      bit, in any batch (a long clip can be streamed in chunks).
    """

    def __init__(
        self,
        *,
        V_source: np.ndarray,
        F_source: np.ndarray,
        V_target: np.ndarray,
        F_target: np.ndarray,
        pairs: np.ndarray,
        markers: np.ndarray,
        similarity: Similarity | None = None,
        constraints: Constraints | None = None,
        solver: str = "auto",
        pair_weight: str = "count",
    ) -> None:
        if pair_weight not in PAIR_WEIGHTS:
            raise ConfigError(
                f"pair_weight: expected 'count' or 'area', found {quoted(pair_weight)}"
            )
        self.pair_weight = pair_weight
        V_source, F_source = checked_mesh(V_source, F_source, "source")
        V_target, F_target = checked_mesh(V_target, F_target, "target")
        self.markers = checked_markers(markers, n_source=len(V_source), n_target=len(V_target))
        pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
        if len(pairs) == 0:
            raise CorrespondenceError("the correspondence has no triangle pairs")
        if pairs.min() < 0 or pairs[:, 0].max() >= len(F_source) or pairs[:, 1].max() >= len(
            F_target
        ):
            raise CorrespondenceError(
                "correspondence pairs refer to triangles the meshes do not have; "
                "it was made for other meshes: run deftransfer correspond again"
            )
        if similarity is None:
            similarity = rest_similarity(V_source[self.markers[:, 0]],
                                         V_target[self.markers[:, 1]]).similarity
        self.similarity = similarity
        self.constraints = checked_constraints(
            constraints or Constraints(), n_source=len(V_source), n_target=len(V_target)
        )
        self.V_source, self.F_source = V_source, F_source
        self.V_target, self.F_target = V_target, F_target
        self._V_aligned = similarity.apply(V_source)
        self._solver_name = solver

        ok_s = relative_areas(V_source, F_source) >= DEGENERATE_AREA
        ok_t = ~degenerate_triangles(V_target, F_target)
        pairs = pairs[ok_s[pairs[:, 0]] & ok_t[pairs[:, 1]]]
        if len(pairs) == 0:
            raise CorrespondenceError("every correspondence pair has a degenerate triangle")
        self._pairs = pairs
        self._setup_source_gradients(pairs, ok_s)
        self._setup_system(pairs, ok_t)
        self._setup_parts()
        self._size_source = surface_size(V_source, F_source)
        # The factorisation for the pose-independent constraints, and a few for `still`.
        self._base = FixedSolver(self._M, np.flatnonzero(self._base_known[0]),
                                 active=self._in_faces, backend=solver, many_solves=True)
        self._cache: OrderedDict[bytes, FixedSolver] = OrderedDict()
        #: Factorisations of the target's system so far (1, plus one per new `still` set).
        self.factorisations = 1
        #: Seconds spent in each stage of :meth:`transfer_many` so far: "frames" (pose
        #: checks, the source's motion, frames and gradients), "rhs" (right-hand sides),
        #: "still" (pose-dependent constraint sets), "solve" (back-substitutions),
        #: "placement" (parts and orphans).
        self.timings: dict[str, float] = {}
        #: The clock :attr:`timings` reads: wall time; ``time.process_time`` for CPU time.
        self.clock = time.perf_counter
        self.factor = self._base.factor
        self.backend = self._base.backend

    # ----------------------------------------------------------------------------------
    # Set-up, in the order the constructor runs it.

    def _setup_source_gradients(self, pairs: np.ndarray, ok_s: np.ndarray) -> None:
        """Which source gradients each pair uses: slivers borrow their neighbours'."""
        rel_s = relative_areas(self.V_source, self.F_source)
        used = np.unique(pairs[:, 0])
        borrow = _sliver_borrowing(self.F_source, used, ok_s, ok_s & (rel_s < SLIVER_AREA))
        self._src_tris = np.unique(borrow.indices)  # triangles whose gradients are computed
        self._F_src = self.F_source[self._src_tris]
        self._frames_to_gradients = frame_gradient_operator(
            frame_inverses(self._V_aligned, self._F_src))
        borrow.indices = np.searchsorted(self._src_tris, borrow.indices)
        self._borrow = sp.csr_matrix((borrow.data, borrow.indices, borrow.indptr),
                                     shape=(len(used), len(self._src_tris)))
        self._used_src = used

    def _setup_system(self, pairs: np.ndarray, ok_t: np.ndarray) -> None:
        """The system matrix, the right-hand-side operator and the fill of uncovered triangles."""
        n_t = len(self.V_target)
        keep_t = np.flatnonzero(ok_t)
        Ft = self.F_target[keep_t]
        m_t = len(Ft)
        tgt_local = np.searchsorted(keep_t, pairs[:, 1])
        src_local = np.searchsorted(self._used_src, pairs[:, 0])
        pair_sum = sp.csr_matrix(
            (np.ones(len(pairs)), (tgt_local, src_local)), shape=(m_t, len(self._used_src))
        )
        pair_sum.sum_duplicates()
        count = np.asarray(pair_sum.sum(axis=1)).ravel()
        covered = count > 0
        # Which source triangles each kept target triangle is paired with (for `still`).
        self._pair_incidence = (pair_sum > 0).astype(np.float64).tocsr()
        pair_sum = (pair_sum @ self._borrow).tocsr()
        # Mean source gradient of each covered target triangle's pairs.
        mean = (sp.diags(np.where(covered, 1.0 / np.maximum(count, 1), 0.0)) @ pair_sum).tocsr()

        # sum_i k_i || G_i x - mean_i ||^2: k_i its pairs' count, or its relative area.
        weight = triangle_weights(self.V_target, Ft, count, self.pair_weight)
        G = gradient_operator(Ft, frame_inverses(self.V_target, Ft), n_t)
        GtK = (G.T @ sp.diags(np.repeat(weight, 3))).tocsr()
        self._M = (GtK @ G).tocsr()
        self._rhs_covered = (GtK @ sp.kron(mean, sp.identity(3))).tocsr()
        self.uncovered_target_triangles = keep_t[~covered]
        self._fill = HarmonicFill(Ft, covered, mean, GtK, self._solver_name)
        self.isolated_uncovered = self._fill.isolated_count
        self._keep_t, self._Ft, self._covered = keep_t, Ft, covered
        self._tgt_local = tgt_local

    def _setup_parts(self) -> None:
        """Parts, their anchors, how unconstrained parts are placed, and orphan vertices."""
        n_t = len(self.V_target)
        in_faces = np.zeros(n_t, bool)
        in_faces[self._Ft.ravel()] = True
        self._n_parts, self._part = vertex_components(n_t, self._Ft)
        self._in_faces = in_faces
        anchor = np.full(self._n_parts, -1)
        candidates = np.r_[self.markers[:, 1], np.flatnonzero(in_faces)]
        candidates = candidates[in_faces[candidates]]
        anchor[self._part[candidates[::-1]]] = candidates[::-1]  # first candidate per part wins
        self._anchor = anchor

        c = self.constraints
        self._static = np.zeros(n_t, bool)  # held in every pose: follow and fixed
        self._static[c.follow[:, 1]] = True
        self._static[c.fixed] = True
        # Vertex-triangle incidence of the kept target triangles, for `still`.
        m_t = len(self._Ft)
        self._vt = sp.csr_matrix(
            (np.ones(3 * m_t), (self._Ft.ravel(), np.repeat(np.arange(m_t), 3))),
            shape=(n_t, m_t),
        )
        # Source-vertex incidence of the used source triangles, and the parts' vertices.
        k = len(self._used_src)
        self._src_incidence = sp.csr_matrix(
            (np.ones(3 * k), (np.repeat(np.arange(k), 3), self.F_source[self._used_src].ravel())),
            shape=(k, len(self.V_source)),
        )
        self._part_incidence = sp.csr_matrix(
            (np.ones(n_t), (self._part, np.arange(n_t))), shape=(self._n_parts, n_t))
        self._base_known, self._base_held = self._known(np.zeros((1, n_t), bool))
        self._placement_setup()
        A = vertex_adjacency(n_t, self.F_target)
        self._orphans = np.flatnonzero(~in_faces)
        orphan_adj = A[self._orphans][:, in_faces].tocsr()
        # Only the orphans' neighbours are read; the columns keep their order.
        near = np.unique(orphan_adj.indices)
        self._orphan_adj = orphan_adj[:, near].tocsr()
        self._orphan_near = np.flatnonzero(in_faces)[near]
        self._orphan_degree = np.asarray(self._orphan_adj.sum(axis=1)).ravel()

    def _placement_setup(self) -> None:
        mk = self.markers[self._in_faces[self.markers[:, 1]]]
        self._mk = mk
        self._mk_part = self._part[mk[:, 1]]
        has_marker = np.zeros(self._n_parts, bool)
        has_marker[self._mk_part] = True
        pairs = self._pairs
        pair_part = self._part[self.F_target[pairs[:, 1], 0]]
        use = ~has_marker[pair_part]
        self._pp = pairs[use]
        self._pp_part = pair_part[use]
        # Each part's shift sums its markers' and then its pairs' offsets, in order.
        at = np.r_[self._mk_part, self._pp_part]
        self._shift_sum = sp.csr_matrix(
            (np.ones(len(at)), (at, np.arange(len(at)))), shape=(self._n_parts, len(at)))
        self._shift_count = np.maximum(np.bincount(at, minlength=self._n_parts), 1).astype(float)
        parts_with_faces = np.unique(self._part[self._in_faces])
        held = np.zeros(self._n_parts, bool)
        held[self._part[self._static & self._in_faces]] = True
        no_marker = parts_with_faces[~has_marker[parts_with_faces] & ~held[parts_with_faces]]
        if len(no_marker):
            warnings.warn(
                f"{len(no_marker)} of the target's {len(parts_with_faces)} connected parts have no "
                "marker; they are placed by their matched triangles (add a marker on each part "
                "to place it exactly)",
                DeftransferWarning,
                stacklevel=4,
            )

    # ----------------------------------------------------------------------------------
    # Constraint sets and their factorisations.

    def _known(self, still: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Known target vertices of each pose, from its ``still`` ones (P, n_t): the
        constraints, the ``still`` vertices, and one anchor per part that none of them
        holds, as a (P, n_t) mask; and the (P, n_parts) mask of parts they hold."""
        held = (self._static | still) & self._in_faces
        held_part = (self._part_incidence @ held.T.astype(np.float64)).T > 0
        known = held.copy()
        pose, part = np.nonzero((self._anchor >= 0) & ~held_part)
        known[pose, self._anchor[part]] = True
        return known, held_part

    def _solver(self, known: np.ndarray) -> FixedSolver:
        """The factorisation for a known set: the base one, or one of a few recent ones."""
        if np.array_equal(known, self._base.known):
            return self._base
        key = known.tobytes()
        if key not in self._cache:
            solver = FixedSolver(self._M, known, active=self._in_faces,
                                 backend=self._solver_name, many_solves=True)
            self._cache[key] = solver
            self.factorisations += solver.factor is not None  # none if nothing is free
            if len(self._cache) > _SOLVER_CACHE:
                self._cache.popitem(last=False)
        self._cache.move_to_end(key)
        return self._cache[key]

    def still_vertices(self, V_pose: np.ndarray, tolerance: float = STILL_TOLERANCE) -> np.ndarray:
        """Target vertices that stay at rest in ``V_pose``: (n_t,) bool.

        A source vertex is still when it moves less than ``tolerance`` times the
        source's size; a target vertex is still when every triangle around it is
        matched, and matched only to source triangles whose vertices are all still.
        """
        poses = checked_poses(np.asarray(V_pose)[None], len(self.V_source))
        return self._still(poses - self.V_source, tolerance)[0]

    def _still(self, moves: np.ndarray, tolerance: float) -> np.ndarray:
        """:meth:`still_vertices` of every pose, from its moves ``pose - V_source``
        (P, n_s, 3): (P, n_t) bool. Counts through incidence matrices, so exact."""
        moving_v = np.sqrt((moves * moves).sum(axis=2)) > tolerance * self._size_source
        moving_s = self._src_incidence @ moving_v.T.astype(np.float64)
        bad_t = ((self._pair_incidence @ (moving_s > 0)) > 0) | ~self._covered[:, None]
        return ((self._vt @ bad_t.astype(np.float64)) == 0).T & self._in_faces

    # ----------------------------------------------------------------------------------
    # Per pose: every step is one operation over all the poses of a call (and the same
    # operations, in the same order, for each pose whatever its neighbours), except the
    # back-substitution, which is one per pose: the solvers' multi-column kernels round
    # differently with the number of columns, and one pose at a time is no slower.

    def gradients(self, V_pose: np.ndarray) -> np.ndarray:
        """Deformation gradients, in the target's frame, of the source triangles the pairs
        use: (k, 3, 3)."""
        poses = checked_poses(np.asarray(V_pose)[None], len(self.V_source))
        return np.transpose(self._stacked_gradients(poses).reshape(-1, 3, 3), (0, 2, 1))

    def _stacked_gradients(self, poses: np.ndarray) -> np.ndarray:
        """Transposed deformation gradients (3k, 3P) of ``poses`` (P, n_s, 3): row 3 s + r
        holds row r of ``S_s^T``, column i P + p pose p's coordinate i. The source's
        edges are taken in the target's frame (the similarity's translation cancels)."""
        aligned = np.ascontiguousarray(self.similarity.apply_vectors(poses).transpose(1, 2, 0))
        k, P = len(self._F_src), len(poses)
        out = np.empty((3 * k, 3 * P))
        # A block of triangles at a time, so its frames are still in the cache for the
        # product (1.6 instead of 2.5 ms per camel pose in batches of 64).
        step = max(16, _CACHED_VALUES // (9 * max(P, 1)))
        for s in range(0, k, step):
            e = min(s + step, k)
            W = self._frames_to_gradients[3 * s:3 * e, 3 * s:3 * e]
            out[3 * s:3 * e] = W @ frame_columns(aligned, self._F_src[s:e]).reshape(3 * (e - s), -1)
        return out

    def transfer(self, V_pose: np.ndarray) -> np.ndarray:
        """The target in the source's pose ``V_pose`` (n_s, 3) -> (n_t, 3)."""
        return self.transfer_many(np.asarray(V_pose)[None])[0]

    def transfer_many(self, poses: np.ndarray) -> np.ndarray:
        """The target in each source pose: (P, n_s, 3) -> (P, n_t, 3).

        Each pose's result is the same, bit for bit, whatever poses it is transferred
        with (so a long clip can be transferred in chunks). Poses that share a
        constraint set share one factorisation. The seconds each stage took add up in
        :attr:`timings`.
        """
        clock = self.clock()
        poses = checked_poses(poses, len(self.V_source))
        P, n_t = len(poses), len(self.V_target)
        if P == 0:
            return np.zeros((0, n_t, 3))
        moves = poses - self.V_source
        # Source motion in the target's frame, per pose: s R (pose - reference).
        motion = self.similarity.apply_vectors(moves)
        stacked = self._stacked_gradients(poses)
        clock = self._lap("frames", clock)
        rhs = self._rhs_covered @ stacked + self._fill.rhs(stacked, P)
        del stacked  # the largest array of a call: 9 values per source triangle and pose
        rhs = _pose_major(rhs.reshape(n_t, 3, P))
        clock = self._lap("rhs", clock)
        tolerance = self.constraints.still_tolerance
        if tolerance is None:
            group = np.zeros(P, np.int64)
            known = self._base_known
            held_part = np.broadcast_to(self._base_held, (P, self._n_parts))
        else:
            known, held_part = self._known(self._still(moves, tolerance))
            _, first, group = np.unique(np.packbits(known, axis=1), axis=0,
                                        return_index=True, return_inverse=True)
            order = np.argsort(first)  # sets in the order of their first pose
            group = np.argsort(order)[group.ravel()]
            known = known[np.sort(first)]
        clock = self._lap("still", clock)
        X = np.empty((P, n_t, 3))
        for g in range(len(known)):
            solver = self._solver(np.flatnonzero(known[g]))
            members = np.flatnonzero(group == g)
            values = self._values(solver.known, motion[members])
            for p, value in zip(members, values, strict=True):
                X[p] = solver.solve(rhs[p], value)
        clock = self._lap("solve", clock)
        out = self._placed(X, motion, held_part)
        # Constrained vertices outside every kept triangle take their values too.
        outside = np.flatnonzero(self._static & ~self._in_faces)
        if len(outside):
            out[:, outside] = self._values(outside, motion)
        self._lap("placement", clock)
        return out

    def _lap(self, stage: str, since: float) -> float:
        now = self.clock()
        self.timings[stage] = self.timings.get(stage, 0.0) + now - since
        return now

    def _values(self, known: np.ndarray, motion: np.ndarray) -> np.ndarray:
        """Positions of the known vertices, (P, len(known), 3) for the poses' ``motion``
        (P, n_s, 3): at rest, except ``follow`` targets, which move as their source
        vertices. (Anchors too start at rest; placement moves their parts.)"""
        values = np.repeat(self.V_target[known][None], len(motion), axis=0)
        follow = self.constraints.follow
        where = np.searchsorted(known, follow[:, 1])
        hit = (where < len(known)) & (known[np.minimum(where, len(known) - 1)] == follow[:, 1])
        values[:, where[hit]] += motion[:, follow[hit, 0]]
        return values

    def _placed(self, X: np.ndarray, motion: np.ndarray, held: np.ndarray) -> np.ndarray:
        """Translate every part of the solved targets ``X`` (P, n_t, 3) that no constraint
        holds (``held``: (P, n_parts)) to where the source moved (``motion``: its
        displacement in the target's frame, (P, n_s, 3))."""
        P = len(X)
        X_v, motion_v = X.transpose(1, 0, 2), motion.transpose(1, 0, 2)  # vertex-major views
        offsets = []
        # Parts with markers: mean target marker = reference + mean source marker motion.
        mk = self._mk
        if len(mk):
            offsets.append(self.V_target[mk[:, 1], None] + motion_v[mk[:, 0]] - X_v[mk[:, 1]])
        # Parts without: matched target centroids move as their source centroids.
        pp = self._pp
        if len(pp):
            Ft, Fs = self.F_target[pp[:, 1]], self.F_source[pp[:, 0]]
            offsets.append((self.V_target[Ft][:, :, None] - X_v[Ft]).mean(axis=1)
                           + motion_v[Fs].mean(axis=1))
        # A part with neither markers nor pairs is all uncovered: it keeps the identity
        # gradient and its anchor's rest position, so it stays where the reference is.
        shift = np.zeros((self._n_parts, P, 3))
        if offsets:
            offset = np.concatenate(offsets).reshape(-1, 3 * P)
            shift = (self._shift_sum @ offset).reshape(self._n_parts, P, 3)
            shift /= self._shift_count[:, None, None]
        shift = np.ascontiguousarray(shift.transpose(1, 0, 2))
        shift[held] = 0.0  # parts that constraints hold are where they must be
        out = X
        out += shift[:, self._part] if self._n_parts > 1 else shift
        if len(self._orphans):
            near = self._orphan_near
            disp = (out[:, near] - self.V_target[near]).transpose(1, 0, 2)
            moved = (self._orphan_adj @ disp.reshape(len(near), 3 * P)).reshape(-1, P, 3)
            fallback = motion[:, self.markers[:, 0]].mean(axis=1)
            deg = self._orphan_degree[:, None, None]
            orphan_disp = np.where(deg > 0, moved / np.maximum(deg, 1), fallback[None])
            out[:, self._orphans] = self.V_target[self._orphans] + orphan_disp.transpose(1, 0, 2)
        return out


class HarmonicFill:
    """Gradients for target triangles that no pair covers, from their covered neighbours.

    Their gradients are the harmonic interpolation, over the triangle adjacency
    graph, of the covered triangles' mean gradients (the minimiser of
    ``sum ||T_i - T_j||^2`` over adjacent triangles with the covered ones fixed).
    Without this their vertices could be singular; with it the reference pose and
    any similarity of it still transfer exactly. A region of uncovered triangles
    that touches no covered one keeps the identity gradient: it keeps its shape
    (and orientation) while its part moves.

    Parameters
    ----------
    F : (m, 3) int array
        The target's kept triangles.
    covered : (m,) bool array
    mean : (m, k) sparse matrix
        Each covered triangle's mean over its pairs' source gradients.
    GtK : (n, 3m) sparse matrix
        The weighted transposed gradient operator (right-hand-side side).
    backend : str
    """

    def __init__(self, F: np.ndarray, covered: np.ndarray, mean: sp.csr_matrix,
                 GtK: sp.csr_matrix, backend: str) -> None:
        uncovered = np.flatnonzero(~covered)
        self.isolated_count = 0
        self._factor = None
        if not len(uncovered):
            return
        L = pair_laplacian(triangle_adjacency(F), len(F))
        L_uu = L[uncovered][:, uncovered].tocsc()
        L_uc = L[uncovered][:, covered]
        n_comp, lab = connected_components(L_uu, directed=False)
        touches = np.zeros(n_comp, bool)
        touches[lab[np.asarray(abs(L_uc).sum(axis=1)).ravel() > 0]] = True
        self._isolated = ~touches[lab]
        self.isolated_count = int(self._isolated.sum())
        if self._isolated.any():
            L_uu = (L_uu + sp.diags(self._isolated.astype(float))).tocsc()
        rows3 = (3 * uncovered[:, None] + np.arange(3)).ravel()
        self._factor = Factor(L_uu, backend)
        self._from_covered = (-L_uc @ mean[covered]).tocsr()
        self._GtK_u = GtK[:, rows3].tocsr()

    def rhs(self, stacked: np.ndarray, P: int) -> np.ndarray | float:
        """The uncovered triangles' part of the right-hand side for stacked source gradients
        (3k, 3P) of P poses: (n, 3P), or 0 when every triangle is covered. One solve per
        pose, so a pose's result does not depend on the others."""
        if self._factor is None:
            return 0.0
        k = stacked.shape[0] // 3
        # Columns are (row r of S^T, coordinate i, pose): the identity is r == i.
        mixed = (self._from_covered @ stacked.reshape(k, 9 * P)).reshape(-1, 9, P)
        S_u = np.empty_like(mixed)
        for p in range(P):
            S_u[:, :, p] = self._factor.solve(np.ascontiguousarray(mixed[:, :, p]))
        S_u[self._isolated] = np.eye(3).reshape(9, 1)
        return self._GtK_u @ S_u.reshape(3 * len(S_u), 3 * P)


#: Values per block of :meth:`Transfer._stacked_gradients` (a block of triangles' frame
#: columns in every pose of the call): 72k doubles, a few hundred kB, stay in the cache.
_CACHED_VALUES = 72 * 1024

#: Rows per block of :func:`_pose_major`: its blocks stay in the cache.
_TRANSPOSE_ROWS = 256


def _pose_major(A: np.ndarray) -> np.ndarray:
    """``A`` (n, 3, P) as a (P, n, 3) array, one pose's rows after the other.

    Block by block: a plain transposed copy of the camel's 64 poses takes 3x longer,
    each row landing in another cache line.
    """
    out = np.empty((A.shape[2], A.shape[0], A.shape[1]))
    for start in range(0, len(A), _TRANSPOSE_ROWS):
        out[:, start:start + _TRANSPOSE_ROWS] = A[start:start + _TRANSPOSE_ROWS].transpose(2, 0, 1)
    return out


def triangle_weights(
    V: np.ndarray, F: np.ndarray, count: np.ndarray, pair_weight: str = "count"
) -> np.ndarray:
    """The weight of each target triangle's term in the transfer energy: (m,).

    Parameters
    ----------
    V : (n, 3) float array
    F : (m, 3) int array
        The target's kept (non-degenerate) triangles.
    count : (m,) float array
        Correspondence pairs per triangle (0: uncovered).
    pair_weight : {"count", "area"}
        "count": each pair counts once, so a triangle weighs its number of pairs
        (paper Sec. 4); "area": a triangle weighs its area over the mean area of
        ``F``, divided equally among its pairs.

    Notes
    -----
    The energy is ``sum_i k_i || T_i - mean_i ||_F^2`` (plus a constant), with
    ``mean_i`` the mean of triangle i's pairs' source gradients and ``k_i`` these
    weights: the pairs of one triangle weigh the same, so the mean is the same
    under either weighting. Under "area" it is a sum of area times squared error,
    an integral over the target's surface: a region meshed finely weighs what it
    would meshed coarsely, and a triangle matched to many small source triangles
    weighs no more than one matched once. An uncovered triangle (filled from its
    neighbours) weighs what a one-pair triangle of its size does. On a mesh of
    equal-area triangles each paired once the two weightings agree.

    Examples
    --------
    >>> V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [0, 2, 0.0]])
    >>> F = np.array([[0, 1, 2], [0, 3, 4]])  # areas 1/2 and 2
    >>> triangle_weights(V, F, np.array([2.0, 1.0]), "count").tolist()
    [2.0, 1.0]
    >>> triangle_weights(V, F, np.array([2.0, 1.0]), "area").tolist()
    [0.4, 1.6]
    """
    if pair_weight == "count":
        return np.where(count > 0, count, 1.0)
    area = np.linalg.norm(face_normals(V, F, unit=False), axis=1)
    return area / area.mean()


def _sliver_borrowing(
    F: np.ndarray, used: np.ndarray, ok: np.ndarray, sliver: np.ndarray
) -> sp.csr_matrix:
    """Which source gradients stand for each used source triangle: (len(used), m) rows.

    A regular triangle stands for itself; a sliver for the mean of its regular
    edge neighbours (itself if it has none).
    """
    rows = np.arange(len(used))
    cols = used.copy()
    vals = np.ones(len(used))
    is_sliver = sliver[used]
    if is_sliver.any():
        adj = triangle_adjacency(F)
        adj = np.vstack([adj, adj[:, ::-1]])
        regular = ok & ~sliver
        adj = adj[sliver[adj[:, 0]] & regular[adj[:, 1]]]
        where = np.searchsorted(used, adj[:, 0])
        hit = (where < len(used)) & (used[np.minimum(where, len(used) - 1)] == adj[:, 0])
        adj, where = adj[hit], where[hit]
        deg = np.bincount(where, minlength=len(used))
        lonely = is_sliver & (deg == 0)
        keep = ~is_sliver | lonely
        rows = np.r_[rows[keep], where]
        cols = np.r_[cols[keep], adj[:, 1]]
        vals = np.r_[vals[keep], 1.0 / deg[where]]
    return sp.csr_matrix((vals, (rows, cols)), shape=(len(used), len(F)))


def transfer_poses(poses: np.ndarray, **transfer) -> np.ndarray:
    """One-shot convenience: ``Transfer(**transfer).transfer_many(poses)``, the target in
    every pose of ``poses`` (P, n_s, 3); ``transfer`` are :class:`Transfer`'s keywords."""
    return Transfer(**transfer).transfer_many(poses)

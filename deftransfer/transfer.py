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

import threading
import time
import warnings

import numpy as np
import scipy.sparse as sp

from .constraint_sets import ConstraintSets
from .contacts import ContactReport, Contacts, closed_contacts
from .errors import ConfigError, CorrespondenceError, DeftransferWarning, quoted
from .fill import HarmonicFill
from .geometry import (
    degenerate_triangles,
    face_normals,
    frame_columns,
    frame_inverses,
    lengths,
    relative_areas,
    surface_size,
    triangle_adjacency,
    vertex_components,
)
from .linalg import FixedSolver
from .mesh import Parts
from .pieces import PairedMeshes
from .placement import Placement
from .rigid import PieceReport, RigidPieces
from .settings import (
    CONTACT_GAP_RATIO,
    DEGENERATE_AREA,
    PAIR_WEIGHTS,
    SLIVER_AREA,
    STILL_TOLERANCE,
    Constraints,
)
from .similarity import Similarity, rest_similarity
from .sparse_operators import frame_gradient_operator, gradient_operator
from .validate import checked_constraints, checked_markers, checked_mesh, checked_poses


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
      :func:`deftransfer.sparse_operators.gradient_operator`): the unknowns are the
      target's vertices only.
    * Target triangles that no pair covers take the deformation of their
      neighbours (:class:`deftransfer.fill.HarmonicFill`).
    * Every triangle's pairs enter as one term, ``k_i || T_i - mean_i ||^2``, with
      ``k_i`` from :func:`triangle_weights`: the matrix and the right-hand side
      share one weighted operator.
    * The energy is invariant to translating each connected part of the target;
      that freedom is removed exactly by fixing one vertex per part that no
      constraint holds, and each such part is then placed where the source moved:
      its marker vertices move on average as ``s R`` times the source's marker
      motion. A part without markers follows the source triangles matched to it
      (:mod:`deftransfer.placement`). The reference pose gives back the target
      reference exactly.
    * Constrained vertices are eliminated unknowns too. A constraint set that is
      the same for every pose (``follow``, ``fixed``) keeps the one factorisation;
      ``still`` changes the set per pose, and each new set costs a numeric
      factorisation of its free block, in the base factorisation's order
      (:mod:`deftransfer.constraint_sets`).
    * After the solve, pieces whose source moves rigidly move rigidly, pieces it
      leaves still stay at rest (:mod:`deftransfer.rigid`); with ``contacts``, places
      the source pose brings together meet (:mod:`deftransfer.contacts`).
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
        source_parts: Parts | None = None,
        target_parts: Parts | None = None,
    ) -> None:
        pairs = self._checked(V_source, F_source, V_target, F_target, pairs, markers,
                              similarity, constraints, pair_weight)
        self._solver_name = solver
        self._setup_source_gradients(pairs, self._ok_s)
        self._setup_system(pairs, self._ok_t)
        self._size_source = surface_size(self.V_source, self.F_source)
        self._setup_parts(pairs)
        still = self.constraints.still_tolerance
        still = (STILL_TOLERANCE if still is None else still) * self._size_source
        meshes = PairedMeshes(self.V_source, self.F_source, self.V_target, self.F_target,
                              pairs, source_parts, target_parts)
        self._pieces = RigidPieces(
            meshes, rotation=self.similarity.rotation, held=self._sets.static,
            marked=np.isin(np.arange(len(self.V_target)), self.markers[:, 1]),
            rigid=self.constraints.rigid, not_rigid=self.constraints.not_rigid,
            still_tolerance=still)
        #: What :mod:`deftransfer.rigid` did in every pose transferred so far, in order.
        self.piece_reports: list[PieceReport] = []
        self._contacts = Contacts(
            meshes, size_source=self._size_source,
            still_tolerance=still) if self.constraints.contacts else None
        #: The contacts (:mod:`deftransfer.contacts`) of every pose transferred so far.
        self.contact_reports: list[ContactReport] = []
        #: Seconds spent in each stage of :meth:`transfer_many` so far: "frames" (pose
        #: checks, the source's motion and frames), "rhs" (right-hand sides), "still"
        #: (pose-dependent constraint sets), "factorisation" (of the sets not factorised
        #: yet), "solve" (back-substitutions), "contacts" (detected and closed),
        #: "placement" (parts and orphan vertices), "pieces" (rigid, still and orphan
        #: pieces).
        self.timings: dict[str, float] = {}
        #: The clock :attr:`timings` reads: wall time; ``time.process_time`` for CPU time.
        self.clock = time.perf_counter
        self._kept = threading.local()  # arrays a thread's calls reuse (_frame_columns)
        self.factor = self._sets.base.factor
        self.backend = self._sets.base.backend

    @property
    def factorisations(self) -> int:
        """Factorisations of the target's system so far (1, plus one per new `still` set)."""
        return self._sets.factorisations

    @property
    def share_order(self) -> bool:
        """Factorise ``still`` sets in the base factorisation's order (True), or each in
        one of its own (False: the same to round-off, twice the time; for checks)."""
        return self._sets.share_order

    @share_order.setter
    def share_order(self, value: bool) -> None:
        self._sets.share_order = bool(value)

    def _checked(self, V_source, F_source, V_target, F_target, pairs, markers, similarity,
                 constraints, pair_weight) -> np.ndarray:
        """Check and keep the inputs; the pairs whose triangles both have frames."""
        if pair_weight not in PAIR_WEIGHTS:
            raise ConfigError(
                f"pair_weight: expected 'count' or 'area', found {quoted(pair_weight)}")
        self.pair_weight = pair_weight
        V_source, F_source = checked_mesh(V_source, F_source, "source")
        V_target, F_target = checked_mesh(V_target, F_target, "target")
        self.markers = checked_markers(markers, n_source=len(V_source), n_target=len(V_target))
        pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
        if len(pairs) == 0:
            raise CorrespondenceError("the correspondence has no triangle pairs")
        if (pairs.min() < 0 or pairs[:, 0].max() >= len(F_source)
                or pairs[:, 1].max() >= len(F_target)):
            raise CorrespondenceError(
                "correspondence pairs refer to triangles the meshes do not have; "
                "it was made for other meshes: run deftransfer correspond again")
        if similarity is None:
            similarity = rest_similarity(V_source[self.markers[:, 0]],
                                         V_target[self.markers[:, 1]]).similarity
        self.similarity = similarity
        self.constraints = checked_constraints(
            constraints or Constraints(), n_source=len(V_source), n_target=len(V_target))
        self.V_source, self.F_source = V_source, F_source
        self.V_target, self.F_target = V_target, F_target
        self._V_aligned = similarity.apply(V_source)
        self._ok_s = relative_areas(V_source, F_source) >= DEGENERATE_AREA
        self._ok_t = ~degenerate_triangles(V_target, F_target)
        pairs = pairs[self._ok_s[pairs[:, 0]] & self._ok_t[pairs[:, 1]]]
        if len(pairs) == 0:
            raise CorrespondenceError("every correspondence pair has a degenerate triangle")
        return pairs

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
        # The right-hand side from the source's frame columns, and the fill's gradients.
        self._rhs_frames = (self._rhs_covered @ self._frames_to_gradients).tocsr()
        self._fill_rows = (3 * self._fill.reads[:, None] + np.arange(3)).ravel()
        W = self._frames_to_gradients[self._fill_rows]
        self._fill_gradients = W[:, self._fill_rows].tocsr()
        self.isolated_uncovered = self._fill.isolated_count
        self._keep_t, self._Ft, self._covered = keep_t, Ft, covered
        self._tgt_local = tgt_local


    def _setup_parts(self, pairs: np.ndarray) -> None:
        """Parts and their anchors, the constraint sets and their factorisations, and
        where unconstrained parts go."""
        n_t = len(self.V_target)
        in_faces = np.zeros(n_t, bool)
        in_faces[self._Ft.ravel()] = True
        self._n_parts, self._part = vertex_components(n_t, self._Ft)
        self._in_faces = in_faces
        anchor = np.full(self._n_parts, -1)
        candidates = np.r_[self.markers[:, 1], np.flatnonzero(in_faces)]
        candidates = candidates[in_faces[candidates]]
        anchor[self._part[candidates[::-1]]] = candidates[::-1]  # first candidate per part wins
        # Incidences for `still`: kept target triangles' vertices, used source triangles'.
        m_t, k = len(self._Ft), len(self._used_src)
        vt = sp.csr_matrix((np.ones(3 * m_t), (self._Ft.ravel(), np.repeat(np.arange(m_t), 3))),
                           shape=(n_t, m_t))
        src_incidence = sp.csr_matrix(
            (np.ones(3 * k), (np.repeat(np.arange(k), 3), self.F_source[self._used_src].ravel())),
            shape=(k, len(self.V_source)))
        self._sets = ConstraintSets(
            M=self._M, constraints=self.constraints, in_faces=in_faces, part=self._part,
            anchor=anchor, still_incidence=(src_incidence, self._pair_incidence, vt,
                                            self._covered),
            size_source=self._size_source, backend=self._solver_name)
        self._placement = Placement(
            V_source=self.V_source, F_source=self.F_source, V_target=self.V_target,
            F_target=self.F_target, markers=self.markers, pairs=pairs, part=self._part,
            in_faces=in_faces)

    def still_vertices(self, V_pose: np.ndarray, tolerance: float = STILL_TOLERANCE) -> np.ndarray:
        """Target vertices that stay at rest in ``V_pose``: (n_t,) bool.

        A source vertex is still when it moves less than ``tolerance`` times the
        source's size; a target vertex is still when every triangle around it is
        matched, and matched only to source triangles whose vertices are all still.
        """
        poses = checked_poses(np.asarray(V_pose)[None], len(self.V_source))
        return self._sets.still(lengths(poses - self.V_source), tolerance)[0]

    # ----------------------------------------------------------------------------------
    # Per pose: every step is one operation over all the poses of a call (and the same
    # operations, in the same order, for each pose whatever its neighbours), except the
    # back-substitution, which is one per pose: the solvers' multi-column kernels round
    # differently with the number of columns, and one pose at a time is no slower.

    def gradients(self, V_pose: np.ndarray) -> np.ndarray:
        """Deformation gradients, in the target's frame, of the source triangles the pairs
        use: (k, 3, 3)."""
        poses = checked_poses(np.asarray(V_pose)[None], len(self.V_source))
        stacked = self._frames_to_gradients @ self._frame_columns(poses)
        return np.transpose(stacked.reshape(-1, 3, 3), (0, 2, 1))

    def _frame_columns(self, poses: np.ndarray) -> np.ndarray:
        """The used source triangles' frame columns (3k, 3P) in ``poses`` (P, n_s, 3), in
        the target's frame (the similarity's translation cancels): row 3 s + j holds
        column j of triangle s's frame, column i P + p pose p's coordinate i. The
        frame-to-gradient operator takes them to the rows of the transposed gradients."""
        aligned = np.ascontiguousarray(self.similarity.apply_vectors(poses).transpose(1, 2, 0))
        k, P = len(self._F_src), len(poses)
        # Into an array this thread keeps between calls: a fresh one (60 MB for a batch of
        # the ICT head's shapes) is fresh pages from the system every call, whose faults
        # cost 5-12 against 3-5 ms a shape. Every value is written anew.
        out = getattr(self._kept, "frames", None)
        if out is None or out.shape != (3 * k, 3 * P):
            out = np.empty((3 * k, 3 * P))
            if out.nbytes <= _KEPT_FRAMES:
                self._kept.frames = out
        # A block of triangles at a time, so each step's arrays stay in the cache (3.5
        # against 2.0 ms a pose for the ICT head's 52k triangles in batches of 16).
        step = max(16, _CACHED_VALUES // (9 * max(P, 1)))
        for s in range(0, k, step):
            e = min(s + step, k)
            out[3 * s:3 * e] = frame_columns(aligned, self._F_src[s:e]).reshape(3 * (e - s), -1)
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
        frames = self._frame_columns(poses)
        clock = self._lap("frames", clock)
        # One product from the frames: the gradients' operator is folded into the matrix.
        rhs = self._rhs_frames @ frames
        if self._fill.active:  # the gradients of the few triangles the fill reads
            rhs += self._fill.rhs(self._fill_gradients @ frames[self._fill_rows], P)
        del frames  # the largest array of a call: 9 values per source triangle and pose
        rhs = _pose_major(rhs.reshape(n_t, 3, P))
        clock = self._lap("rhs", clock)
        # Each source vertex's distance from rest, for the still sets, contacts and pieces
        # (computed once).
        distance = (lengths(moves) if self.constraints.still_tolerance is not None
                    or self._contacts is not None or len(self._pieces.pieces) else None)
        known, group, held_part = self._sets.per_pose(P, distance)
        clock = self._lap("still", clock)
        X = self._solved(rhs, poses, motion, known, group, distance)
        clock = self.clock()  # _solved laps its own stages
        out = self._placement.placed(X, motion, held_part)
        # Constrained vertices outside every kept triangle take their values too.
        outside = np.flatnonzero(self._sets.static & ~self._in_faces)
        if len(outside):
            out[:, outside] = self._sets.values(outside, motion, self.V_target)
        clock = self._lap("placement", clock)
        self.piece_reports.extend(self._pieces.apply(out, poses, distance))
        self._lap("pieces", clock)
        return out

    def _solved(self, rhs: np.ndarray, poses: np.ndarray, motion: np.ndarray,
                known: np.ndarray, group: np.ndarray,
                distance: np.ndarray | None) -> np.ndarray:
        """Back-substitute each pose with its constraint set's factorisation, and close
        its contacts: (P, n_t, 3)."""
        P = len(poses)
        X = np.empty((P, len(self.V_target), 3))
        reports = [ContactReport(np.zeros((0, 2), np.int64))] * P
        clock = self.clock()
        for g in range(len(known)):
            solver = self._sets.solver(np.flatnonzero(known[g]))
            clock = self._lap("factorisation", clock)
            members = np.flatnonzero(group == g)
            values = self._sets.values(solver.known, motion[members], self.V_target)
            for p, value in zip(members, values, strict=True):
                X[p] = solver.solve(rhs[p], value)
                clock = self._lap("solve", clock)
                reports[p] = self._closed(X[p], poses[p], solver,
                                          None if distance is None else distance[p])
                clock = self._lap("contacts", clock)
        for p, report in enumerate(reports):
            if report.count and report.closed.min() < 1.0:
                worst = int(np.argmin(report.closed))
                a, b = report.pairs[worst]
                warnings.warn(
                    f"pose {len(self.contact_reports) + p + 1}: a contact closes only "
                    f"{100 * report.closed[worst]:.0f} % of the way on the target (at target "
                    f"vertices {a} and {b}): closing it fully would fold a triangle",
                    DeftransferWarning, stacklevel=3)
        self.contact_reports.extend(reports)
        return X

    def _closed(self, X: np.ndarray, pose: np.ndarray, solver: FixedSolver,
                distance: np.ndarray | None) -> ContactReport:
        """Close the pose's contacts on the solved target ``X`` (n_t, 3; in place)."""
        if self._contacts is None:
            return ContactReport(np.zeros((0, 2), np.int64))
        source_pairs = self._contacts.detect(pose, distance)
        target_pairs, which, W_a, W_b = self._contacts.counterparts(source_pairs)
        if not len(target_pairs):
            return ContactReport(target_pairs)
        i, j = source_pairs[which, 0], source_pairs[which, 1]
        gaps = self.similarity.apply_vectors(pose[i] - pose[j])
        held = np.zeros(len(self.V_target), bool)
        held[solver.known] = True
        # Pairs the solve has closed by itself (to CONTACT_GAP_RATIO / 2 of their opening on
        # the target) need nothing, nor pairs whose two ends are both held.
        width = np.linalg.norm((W_a - W_b) @ self.V_target, axis=1)
        error = np.linalg.norm((W_a - W_b) @ X - gaps, axis=1)
        moves = np.asarray(abs(W_a - W_b) @ ~held).ravel() > 0
        need = np.flatnonzero((error > CONTACT_GAP_RATIO / 2 * width) & moves)
        if not len(need):
            return ContactReport(target_pairs[:0])
        zeros = np.zeros((len(solver.known), len(need)))
        X[:], closed = closed_contacts(X, W_a[need], W_b[need], gaps[need],
                                       lambda B: solver.solve(B, zeros), self._Ft, self._part)
        return ContactReport(target_pairs[need], closed)

    def _lap(self, stage: str, since: float) -> float:
        now = self.clock()
        self.timings[stage] = self.timings.get(stage, 0.0) + now - since
        return now



#: Values per block of :meth:`Transfer._frame_columns` (a block of triangles' frame
#: columns in every pose of the call): 72k doubles, a few hundred kB, stay in the cache.
_CACHED_VALUES = 72 * 1024

#: Bytes of frame columns, at most, that :meth:`Transfer._frame_columns` keeps between
#: calls (a scan-sized target's batch is left to the allocator).
_KEPT_FRAMES = 256 * 2**20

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

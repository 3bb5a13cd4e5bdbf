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

import warnings
from collections import OrderedDict

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .errors import ConfigError, CorrespondenceError, DeftransferWarning, quoted
from .geometry import (
    deformation_gradients,
    degenerate_triangles,
    face_normals,
    frame_inverses,
    relative_areas,
    surface_size,
    triangle_adjacency,
    vertex_adjacency,
    vertex_components,
)
from .linalg import Factor, FixedSolver
from .operators import gradient_operator, pair_laplacian
from .settings import DEGENERATE_AREA, PAIR_WEIGHTS, SLIVER_AREA, STILL_TOLERANCE, Constraints
from .similarity import Similarity, rest_similarity
from .validate import checked_constraints, checked_markers, checked_mesh, checked_pose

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
        self._base = FixedSolver(self._M, self._known(np.zeros(len(V_target), bool))[0],
                                 active=self._in_faces, backend=solver, many_solves=True)
        self._cache: OrderedDict[bytes, FixedSolver] = OrderedDict()
        #: Factorisations of the target's system so far (1, plus one per new `still` set).
        self.factorisations = 1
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
        self._W_source = frame_inverses(self._V_aligned, self.F_source[self._src_tris])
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
        self._placement_setup()
        A = vertex_adjacency(n_t, self.F_target)
        self._orphans = np.flatnonzero(~in_faces)
        self._orphan_adj = A[self._orphans][:, in_faces]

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
        """Sorted known target vertices (constraints, ``still`` ones, and one anchor per
        part that none of them holds) and the mask of parts they hold."""
        held = (self._static | still) & self._in_faces
        held_part = np.zeros(self._n_parts, bool)
        held_part[self._part[held]] = True
        anchors = self._anchor[(self._anchor >= 0) & ~held_part]
        return np.union1d(np.flatnonzero(held), anchors), held_part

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
        moving_v = np.linalg.norm(V_pose - self.V_source, axis=1) > tolerance * self._size_source
        moving_s = moving_v[self.F_source[self._used_src]].any(axis=1).astype(np.float64)
        bad_t = ((self._pair_incidence @ moving_s) > 0) | ~self._covered
        return (self._vt @ bad_t.astype(np.float64) == 0) & self._in_faces

    # ----------------------------------------------------------------------------------
    # Per pose.

    def gradients(self, V_pose: np.ndarray) -> np.ndarray:
        """Deformation gradients, in the target's frame, of the source triangles the pairs
        use: (k, 3, 3)."""
        aligned = self.similarity.apply(V_pose)
        return deformation_gradients(aligned, self.F_source[self._src_tris], self._W_source)

    def _rhs(self, S: np.ndarray) -> np.ndarray:
        """Right-hand sides for gradients ``S`` of shape (P, k, 3, 3) -> (n_t, 3P)."""
        P, k = S.shape[:2]
        # Rows 3 s + r hold row r of S_s^T; columns are (coordinate, pose).
        stacked = np.ascontiguousarray(np.transpose(S, (1, 3, 2, 0))).reshape(3 * k, 3 * P)
        return self._rhs_covered @ stacked + self._fill.rhs(stacked, P)

    def transfer(self, V_pose: np.ndarray) -> np.ndarray:
        """The target in the source's pose ``V_pose`` (n_s, 3) -> (n_t, 3)."""
        return self.transfer_many(np.asarray(V_pose)[None])[0]

    def transfer_many(self, poses: np.ndarray) -> np.ndarray:
        """The target in each source pose: (P, n_s, 3) -> (P, n_t, 3).

        Poses that share a constraint set share one solve.
        """
        poses = np.asarray(poses, np.float64)
        if poses.ndim != 3:
            raise ValueError(f"poses must have shape (P, n, 3), got {poses.shape}")
        for i, pose in enumerate(poses):
            checked_pose(pose, len(self.V_source), f"pose {i}")
        P, n_t = len(poses), len(self.V_target)
        S = np.stack([self.gradients(pose) for pose in poses])
        rhs = self._rhs(S).reshape(n_t, 3, P)
        c = self.constraints
        still = np.zeros((P, n_t), bool)
        if c.still_tolerance is not None:
            still = np.stack([self.still_vertices(pose, c.still_tolerance) for pose in poses])
        # Source motion in the target's frame, per pose: s R (pose - reference).
        motion = self.similarity.apply_vectors(poses - self.V_source)
        known_sets = [self._known(s) for s in still]
        keys = [k.tobytes() for k, _ in known_sets]
        X = np.zeros((n_t, 3, P))
        for key in dict.fromkeys(keys):
            group = [i for i, k in enumerate(keys) if k == key]
            solver = self._solver(known_sets[group[0]][0])
            values = self._values(solver.known, motion[group])
            X[:, :, group] = solver.solve(
                rhs[:, :, group].reshape(n_t, -1), values.reshape(len(values), -1)
            ).reshape(n_t, 3, len(group))
        X = X.transpose(2, 0, 1)  # (P, n_t, 3)
        out = np.stack([self._placed(x, m, held) for x, m, (_, held) in zip(X, motion, known_sets,
                                                                            strict=True)])
        # Constrained vertices outside every kept triangle take their values too.
        outside = np.flatnonzero(self._static & ~self._in_faces)
        if len(outside):
            out[:, outside] = np.transpose(self._values(outside, motion), (2, 0, 1))
        return out

    def _values(self, known: np.ndarray, motion: np.ndarray) -> np.ndarray:
        """Positions of the known vertices, (len(known), 3, P) for the poses' ``motion``:
        at rest, except ``follow`` targets, which move as their source vertices.
        (Anchors too start at rest; placement moves their parts.)"""
        values = np.repeat(self.V_target[known][:, :, None], len(motion), axis=2)
        follow = self.constraints.follow
        where = np.searchsorted(known, follow[:, 1])
        hit = (where < len(known)) & (known[np.minimum(where, len(known) - 1)] == follow[:, 1])
        values[where[hit]] += np.transpose(motion[:, follow[hit, 0]], (1, 2, 0))
        return values

    def _placed(self, X: np.ndarray, motion: np.ndarray, held: np.ndarray) -> np.ndarray:
        """Translate every part of the solved target ``X`` that no constraint holds to where
        the source moved (``motion``: its displacement in the target's frame)."""
        n_parts, part = self._n_parts, self._part
        shift = np.zeros((n_parts, 3))
        counts = np.zeros(n_parts)
        # Parts with markers: mean target marker = reference + mean source marker motion.
        mk = self._mk
        if len(mk):
            delta = self.V_target[mk[:, 1]] + motion[mk[:, 0]] - X[mk[:, 1]]
            np.add.at(shift, self._mk_part, delta)
            np.add.at(counts, self._mk_part, 1)
        # Parts without: matched target centroids move as their source centroids.
        pp = self._pp
        if len(pp):
            Ft, Fs = self.F_target[pp[:, 1]], self.F_source[pp[:, 0]]
            delta = (self.V_target[Ft] - X[Ft]).mean(1) + motion[Fs].mean(1)
            np.add.at(shift, self._pp_part, delta)
            np.add.at(counts, self._pp_part, 1)
        # A part with neither markers nor pairs is all uncovered: it keeps the identity
        # gradient and its anchor's rest position, so it stays where the reference is.
        shift /= np.maximum(counts, 1)[:, None]
        shift[held] = 0.0  # parts that constraints hold are where they must be
        out = X + shift[part]
        if len(self._orphans):
            disp = out[self._in_faces] - self.V_target[self._in_faces]
            deg = np.asarray(self._orphan_adj.sum(axis=1)).ravel()
            moved = self._orphan_adj @ disp
            fallback = motion[self.markers[:, 0]].mean(0)
            orphan_disp = np.where(
                deg[:, None] > 0, moved / np.maximum(deg, 1)[:, None], fallback
            )
            out[self._orphans] = self.V_target[self._orphans] + orphan_disp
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
        (3k, 3P) of P poses: (n, 3P), or 0 when every triangle is covered."""
        if self._factor is None:
            return 0.0
        k = stacked.shape[0] // 3
        S_u = self._factor.solve(self._from_covered @ stacked.reshape(k, 9 * P))
        # Columns are (row j of S^T, coordinate i, pose): the identity is j == i.
        S_u[self._isolated] = np.broadcast_to(np.eye(3)[:, :, None], (3, 3, P)).reshape(1, 9 * P)
        return self._GtK_u @ S_u.reshape(3 * len(S_u), 3 * P)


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


def transfer_poses(
    *,
    V_source: np.ndarray,
    F_source: np.ndarray,
    V_target: np.ndarray,
    F_target: np.ndarray,
    pairs: np.ndarray,
    markers: np.ndarray,
    poses: np.ndarray,
    similarity: Similarity | None = None,
    constraints: Constraints | None = None,
    solver: str = "auto",
    pair_weight: str = "count",
) -> np.ndarray:
    """One-shot convenience: build a :class:`Transfer` and transfer ``poses`` (P, n_s, 3)."""
    solver_ = Transfer(
        V_source=V_source, F_source=F_source, V_target=V_target, F_target=F_target,
        pairs=pairs, markers=markers, similarity=similarity, constraints=constraints,
        solver=solver, pair_weight=pair_weight,
    )
    return solver_.transfer_many(poses)

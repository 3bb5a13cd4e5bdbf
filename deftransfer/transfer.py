"""Deformation transfer: factor once, then every pose is a right-hand side.

Paper Sec. 4: minimise ``sum_j || S_{s_j} - T_{t_j} ||_F^2`` over the deformed
target vertices, where ``S`` are the source pose's deformation gradients and
``(s_j, t_j)`` the correspondence pairs. The matrix depends only on the target
and the pairs, so :class:`Transfer` builds and factorises it once; each pose
then costs one sparse product for the right-hand side and a back-substitution.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .errors import CorrespondenceError, DeftransferWarning
from .geometry import (
    deformation_gradients,
    degenerate_triangles,
    frame_inverses,
    relative_areas,
    triangle_adjacency,
    vertex_adjacency,
    vertex_components,
)
from .linalg import Factor
from .operators import gradient_operator, pair_laplacian
from .settings import DEGENERATE_AREA, SLIVER_AREA
from .validate import checked_markers, checked_mesh, checked_pose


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
    solver : {"auto", "splu", "cholmod"}

    Notes
    -----
    * Fourth vertices are eliminated exactly (see
      :func:`deftransfer.operators.gradient_operator`): the unknowns are the
      target's vertices only.
    * Target triangles that no pair covers take the deformation of their
      neighbours: their gradients are the harmonic interpolation, over the
      triangle adjacency graph, of the covered triangles' mean gradients (the
      minimiser of ``sum ||T_i - T_j||^2`` over adjacent triangles with the covered
      ones fixed). Without this their vertices could be singular; with it the
      reference pose and any similarity of it still transfer exactly. A region of
      uncovered triangles that touches no covered one keeps the identity
      gradient: it keeps its shape (and orientation) while its part moves.
    * The energy is invariant to translating each connected part of the target;
      that freedom is removed exactly by fixing one vertex per part (no
      regulariser), and each part is then placed where the source moved: its
      marker vertices move on average as the source's marker vertices do in the
      pose. A part without markers follows the centroids of the source
      triangles matched to it. The reference pose gives back the target
      reference exactly.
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
        solver: str = "auto",
    ) -> None:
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
        self.V_source, self.F_source = V_source, F_source
        self.V_target, self.F_target = V_target, F_target
        n_t = len(V_target)

        # Source side: frames of the non-degenerate triangles; slivers borrow gradients.
        rel_s = relative_areas(V_source, F_source)
        ok_s = rel_s >= DEGENERATE_AREA
        ok_t = ~degenerate_triangles(V_target, F_target)
        pairs = pairs[ok_s[pairs[:, 0]] & ok_t[pairs[:, 1]]]
        if len(pairs) == 0:
            raise CorrespondenceError("every correspondence pair has a degenerate triangle")
        used = np.unique(pairs[:, 0])
        borrow = _sliver_borrowing(F_source, used, ok_s, ok_s & (rel_s < SLIVER_AREA))
        self._src_tris = np.unique(borrow.indices)  # triangles whose gradients are computed
        self._W_source = frame_inverses(V_source, F_source[self._src_tris])
        borrow.indices = np.searchsorted(self._src_tris, borrow.indices)
        borrow = sp.csr_matrix((borrow.data, borrow.indices, borrow.indptr),
                               shape=(len(used), len(self._src_tris)))
        src_local = np.searchsorted(used, pairs[:, 0])

        # Target side: kept triangles, their pair counts, and the pair-sum operator.
        keep_t = np.flatnonzero(ok_t)
        Ft = F_target[keep_t]
        m_t = len(Ft)
        tgt_local = np.searchsorted(keep_t, pairs[:, 1])
        pair_sum = sp.csr_matrix(
            (np.ones(len(pairs)), (tgt_local, src_local)), shape=(m_t, len(used))
        )
        pair_sum.sum_duplicates()
        count = np.asarray(pair_sum.sum(axis=1)).ravel()
        pair_sum = (pair_sum @ borrow).tocsr()
        covered = count > 0
        # Mean source gradient of each covered target triangle's pairs.
        mean = (sp.diags(np.where(covered, 1.0 / np.maximum(count, 1), 0.0)) @ pair_sum).tocsr()

        # The system matrix: sum_i k_i || G_i x - S_i ||^2 (k_i = 1 for uncovered triangles).
        weight = np.where(covered, count, 1.0)
        G = gradient_operator(Ft, frame_inverses(V_target, Ft), n_t)
        GtK = (G.T @ sp.diags(np.repeat(weight, 3))).tocsr()
        M = (GtK @ G).tocsr()
        # Right-hand side from the stacked source gradients, in one sparse product.
        self._rhs_covered = (GtK @ sp.kron(mean, sp.identity(3))).tocsr()

        # Uncovered triangles: harmonic interpolation of gradients from covered neighbours.
        uncovered = np.flatnonzero(~covered)
        self.uncovered_target_triangles = keep_t[uncovered]
        self._fill = None
        self.isolated_uncovered = 0
        if len(uncovered):
            L = pair_laplacian(triangle_adjacency(Ft), m_t)
            L_uu = L[uncovered][:, uncovered].tocsc()
            L_uc = L[uncovered][:, covered]
            # Regions of uncovered triangles touching no covered one keep their shape.
            n_comp, lab = connected_components(L_uu, directed=False)
            touches = np.zeros(n_comp, bool)
            touches[lab[np.asarray(abs(L_uc).sum(axis=1)).ravel() > 0]] = True
            isolated = ~touches[lab]
            self.isolated_uncovered = int(isolated.sum())
            if isolated.any():
                L_uu = (L_uu + sp.diags(isolated.astype(float))).tocsc()
            rows3 = (3 * uncovered[:, None] + np.arange(3)).ravel()
            self._fill = (
                Factor(L_uu, solver),
                (-L_uc @ mean[covered]).tocsr(),
                GtK[:, rows3].tocsr(),
                isolated,
            )

        # One fixed vertex per connected part removes the translation freedom exactly.
        in_faces = np.zeros(n_t, bool)
        in_faces[Ft.ravel()] = True
        n_parts, part = vertex_components(n_t, Ft)
        self._part = part
        self._n_parts = n_parts
        self._in_faces = in_faces
        anchor = np.full(n_parts, -1)
        candidates = np.r_[self.markers[:, 1], np.flatnonzero(in_faces)]
        candidates = candidates[in_faces[candidates]]
        anchor[part[candidates[::-1]]] = candidates[::-1]  # first candidate per part wins
        anchors = anchor[anchor >= 0]
        free = in_faces.copy()
        free[anchors] = False
        self._free = np.flatnonzero(free)
        self._anchors = anchors
        self.factor = Factor(M[self._free][:, self._free].tocsc(), solver)
        self.backend = self.factor.backend

        # Placement: marker means per part; parts without markers follow their pairs.
        self._placement_setup(pairs, keep_t, tgt_local)
        # Vertices in no kept triangle move with their neighbours.
        A = vertex_adjacency(n_t, F_target)
        self._orphans = np.flatnonzero(~in_faces)
        self._orphan_adj = A[self._orphans][:, in_faces]

    # ----------------------------------------------------------------------------------

    def _placement_setup(self, pairs: np.ndarray, keep_t: np.ndarray, tgt_local: np.ndarray):
        mk = self.markers[self._in_faces[self.markers[:, 1]]]
        self._mk = mk
        mk_part = self._part[mk[:, 1]]
        has_marker = np.zeros(self._n_parts, bool)
        has_marker[mk_part] = True
        self._mk_part = mk_part
        self._has_marker = has_marker
        pair_part = self._part[self.F_target[pairs[:, 1], 0]]
        use = ~has_marker[pair_part]
        self._pp = pairs[use]
        self._pp_part = pair_part[use]
        has_pairs = np.zeros(self._n_parts, bool)
        has_pairs[self._pp_part] = True
        parts_with_faces = np.unique(self._part[self._in_faces])
        unplaced = parts_with_faces[~has_marker[parts_with_faces] & ~has_pairs[parts_with_faces]]
        self._unplaced = unplaced
        no_marker = parts_with_faces[~has_marker[parts_with_faces]]
        if len(no_marker):
            warnings.warn(
                f"{len(no_marker)} of the target's {len(parts_with_faces)} connected parts have no "
                "marker; they are placed by their matched triangles (add a marker on each part "
                "to place it exactly)",
                DeftransferWarning,
                stacklevel=3,
            )

    def gradients(self, V_pose: np.ndarray) -> np.ndarray:
        """Deformation gradients of the source triangles used by the pairs: (k, 3, 3)."""
        return deformation_gradients(V_pose, self.F_source[self._src_tris], self._W_source)

    def _rhs(self, S: np.ndarray) -> np.ndarray:
        """Right-hand sides for gradients ``S`` of shape (P, k, 3, 3) -> (n_t, 3P)."""
        P, k = S.shape[:2]
        # Rows 3 s + r hold row r of S_s^T; columns are (coordinate, pose).
        stacked = np.ascontiguousarray(np.transpose(S, (1, 3, 2, 0))).reshape(3 * k, 3 * P)
        rhs = self._rhs_covered @ stacked
        if self._fill is not None:
            factor, from_covered, GtK_u, isolated = self._fill
            S_u = factor.solve(from_covered @ stacked.reshape(k, 9 * P))
            # Columns are (row j of S^T, coordinate i, pose): the identity is j == i.
            S_u[isolated] = np.broadcast_to(np.eye(3)[:, :, None], (3, 3, P)).reshape(1, 9 * P)
            rhs += GtK_u @ S_u.reshape(3 * len(S_u), 3 * P)
        return rhs

    def transfer(self, V_pose: np.ndarray) -> np.ndarray:
        """The target in the source's pose ``V_pose`` (n_s, 3) -> (n_t, 3)."""
        return self.transfer_many(np.asarray(V_pose)[None])[0]

    def transfer_many(self, poses: np.ndarray) -> np.ndarray:
        """The target in each source pose: (P, n_s, 3) -> (P, n_t, 3), one solve for all."""
        poses = np.asarray(poses, np.float64)
        if poses.ndim != 3:
            raise ValueError(f"poses must have shape (P, n, 3), got {poses.shape}")
        for i, pose in enumerate(poses):
            checked_pose(pose, len(self.V_source), f"pose {i}")
        P = len(poses)
        S = np.stack([self.gradients(pose) for pose in poses])
        rhs = self._rhs(S)
        X = np.zeros((len(self.V_target), 3 * P))
        X[self._free] = self.factor.solve(rhs[self._free])
        X = X.reshape(len(self.V_target), 3, P).transpose(2, 0, 1)  # (P, n_t, 3)
        return np.stack([self._placed(x, pose) for x, pose in zip(X, poses, strict=True)])

    def _placed(self, X: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """Translate every part of the solved target ``X`` to where the source moved."""
        n_parts, part = self._n_parts, self._part
        shift = np.zeros((n_parts, 3))
        counts = np.zeros(n_parts)
        # Parts with markers: mean target marker = reference + mean source marker motion.
        mk = self._mk
        if len(mk):
            want = self.V_target[mk[:, 1]] + pose[mk[:, 0]] - self.V_source[mk[:, 0]]
            delta = want - X[mk[:, 1]]
            np.add.at(shift, self._mk_part, delta)
            np.add.at(counts, self._mk_part, 1)
        # Parts without: matched target centroids move as their source centroids.
        pp = self._pp
        if len(pp):
            Ft, Fs = self.F_target[pp[:, 1]], self.F_source[pp[:, 0]]
            want = (
                self.V_target[Ft].mean(1) + pose[Fs].mean(1) - self.V_source[Fs].mean(1)
            )
            delta = want - X[Ft].mean(1)
            np.add.at(shift, self._pp_part, delta)
            np.add.at(counts, self._pp_part, 1)
        for p in self._unplaced:  # no information at all: stay where the reference is
            sel = part == p
            shift[p] = (self.V_target[sel] - X[sel]).mean(0)
            counts[p] = 1
        shift /= np.maximum(counts, 1)[:, None]
        out = X + shift[part]
        if len(self._orphans):
            disp = out[self._in_faces] - self.V_target[self._in_faces]
            deg = np.asarray(self._orphan_adj.sum(axis=1)).ravel()
            moved = self._orphan_adj @ disp
            fallback = (pose[self.markers[:, 0]] - self.V_source[self.markers[:, 0]]).mean(0)
            orphan_disp = np.where(
                deg[:, None] > 0, moved / np.maximum(deg, 1)[:, None], fallback
            )
            out[self._orphans] = self.V_target[self._orphans] + orphan_disp
        return out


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
    solver: str = "auto",
) -> np.ndarray:
    """One-shot convenience: build a :class:`Transfer` and transfer ``poses`` (P, n_s, 3)."""
    solver_ = Transfer(
        V_source=V_source, F_source=F_source, V_target=V_target, F_target=F_target,
        pairs=pairs, markers=markers, solver=solver,
    )
    return solver_.transfer_many(poses)

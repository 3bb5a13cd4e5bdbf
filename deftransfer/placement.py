"""Where the transfer puts each connected part of the target.

The transfer's energy is invariant to translating each connected part of the target
(paper Sec. 4: it sees only deformation gradients). The solve fixes one anchor vertex
per part; each part that no constraint holds is then translated to where the source
moved: its marker vertices move on average as ``s R`` times the source's marker motion,
or, for a part without markers, its matched triangles' centroids as their source
triangles' centroids. Vertices in no triangle take the mean motion of their neighbours.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .geometry import vertex_adjacency


class Placement:
    """The translations of the target's parts, and the motion of vertices in no triangle.

    Parameters
    ----------
    V_source, F_source, V_target, F_target : arrays
    markers : (j, 2) int array
    pairs : (k, 2) int array
        The kept correspondence pairs.
    part : (n_t,) int array
        Connected part of every target vertex (through the kept triangles).
    in_faces : (n_t,) bool array
    """

    def __init__(self, *, V_source: np.ndarray, F_source: np.ndarray, V_target: np.ndarray,
                 F_target: np.ndarray, markers: np.ndarray, pairs: np.ndarray,
                 part: np.ndarray, in_faces: np.ndarray) -> None:
        self.V_target, self._part, self._markers = V_target, part, markers
        self._n_parts = int(part.max()) + 1 if len(part) else 0
        mk = markers[in_faces[markers[:, 1]]]
        mk_part = part[mk[:, 1]]
        has_marker = np.zeros(self._n_parts, bool)
        has_marker[mk_part] = True
        pair_part = part[F_target[pairs[:, 1], 0]]
        use = ~has_marker[pair_part]
        pp, pp_part = pairs[use], pair_part[use]
        # Each part's shift is the mean of its markers' and pairs' offsets: a sparse
        # average of target and source positions (a pair's centroid: a third of each
        # corner), so the placement is two sparse products, not gathers of every pair.
        Ft, Fs = F_target[pp[:, 1]], F_source[pp[:, 0]]
        count = np.maximum(np.bincount(np.r_[mk_part, pp_part], minlength=self._n_parts),
                           1).astype(float)
        rows = np.r_[mk_part, np.repeat(pp_part, 3)]
        vals = np.r_[np.ones(len(mk)), np.full(3 * len(Ft), 1.0 / 3.0)] / count[rows]
        self._shift_target = sp.csr_matrix((vals, (rows, np.r_[mk[:, 1], Ft.ravel()])),
                                           shape=(self._n_parts, len(V_target)))
        self._shift_source = sp.csr_matrix((vals, (rows, np.r_[mk[:, 0], Fs.ravel()])),
                                           shape=(self._n_parts, len(V_source)))
        self._shift_rest = self._shift_target @ V_target
        # Only the vertices they read (the markers', for parts with markers) are gathered
        # per pose: 1 ms less a camel pose than turning every vertex of X and the motion
        # vertex-major. Their columns keep their order, so the sums are the same.
        self._shift_target, self._read_target = _read_columns(self._shift_target)
        self._shift_source, self._read_source = _read_columns(self._shift_source)
        self._any = len(rows) > 0
        self._setup_orphans(F_target, in_faces)

    def _setup_orphans(self, F_target: np.ndarray, in_faces: np.ndarray) -> None:
        A = vertex_adjacency(len(self.V_target), F_target)
        self._orphans = np.flatnonzero(~in_faces)
        orphan_adj = A[self._orphans][:, in_faces].tocsr()
        # Only the orphans' neighbours are read; the columns keep their order.
        near = np.unique(orphan_adj.indices)
        self._orphan_adj = orphan_adj[:, near].tocsr()
        self._orphan_near = np.flatnonzero(in_faces)[near]
        self._orphan_degree = np.asarray(self._orphan_adj.sum(axis=1)).ravel()

    def placed(self, X: np.ndarray, motion: np.ndarray, held: np.ndarray) -> np.ndarray:
        """Translate every part of the solved targets ``X`` (P, n_t, 3, in place) that no
        constraint holds (``held``: (P, n_parts)) to where the source moved (``motion``:
        its displacement in the target's frame, (P, n_s, 3)).

        A part with neither markers nor pairs is all uncovered: it keeps the identity
        gradient and its anchor's rest position, so it stays where the reference is.
        """
        P = len(X)
        shift = np.zeros((self._n_parts, P, 3))
        if self._any:
            X_v = X[:, self._read_target].transpose(1, 0, 2).reshape(-1, 3 * P)
            motion_v = motion[:, self._read_source].transpose(1, 0, 2).reshape(-1, 3 * P)
            shift = (self._shift_source @ motion_v - self._shift_target @ X_v).reshape(-1, P, 3)
            shift += self._shift_rest[:, None]
        shift = np.ascontiguousarray(shift.transpose(1, 0, 2))
        shift[held] = 0.0  # parts that constraints hold are where they must be
        out = X
        out += shift[:, self._part] if self._n_parts > 1 else shift
        if len(self._orphans):
            near = self._orphan_near
            disp = (out[:, near] - self.V_target[near]).transpose(1, 0, 2)
            moved = (self._orphan_adj @ disp.reshape(len(near), 3 * P)).reshape(-1, P, 3)
            fallback = motion[:, self._markers[:, 0]].mean(axis=1)
            deg = self._orphan_degree[:, None, None]
            orphan_disp = np.where(deg > 0, moved / np.maximum(deg, 1), fallback[None])
            out[:, self._orphans] = self.V_target[self._orphans] + orphan_disp.transpose(1, 0, 2)
        return out


def _read_columns(A: sp.csr_matrix) -> tuple[sp.csr_matrix, np.ndarray]:
    """``A`` restricted to its non-empty columns, and which columns those are."""
    A = A.tocsr()
    A.sum_duplicates()
    read = np.unique(A.indices)
    return sp.csr_matrix((A.data, np.searchsorted(read, A.indices), A.indptr),
                         shape=(A.shape[0], len(read))), read

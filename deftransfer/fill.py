"""Deformation gradients for target triangles that no correspondence pair covers.

The transfer asks each target triangle to deform like its source triangles; a target
triangle that the correspondence pairs with none (a part of the target the source does
not have, or a region matching left out) would leave its vertices free. It takes the
harmonic interpolation of its covered neighbours' gradients instead, so the reference
pose and any similarity of it still transfer exactly.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .geometry import triangle_adjacency
from .linalg import Factor
from .sparse_operators import pair_laplacian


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
        #: The source triangles (columns of ``mean``) whose gradients :meth:`rhs` reads.
        self.reads = np.zeros(0, np.int64)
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
        from_covered = (-L_uc @ mean[covered]).tocsr()
        from_covered.sum_duplicates()
        self.reads = np.unique(from_covered.indices).astype(np.int64)
        self._from_covered = from_covered[:, self.reads].tocsr()
        self._GtK_u = GtK[:, rows3].tocsr()

    @property
    def active(self) -> bool:
        """Whether some triangle is uncovered (else :meth:`rhs` is 0)."""
        return self._factor is not None

    def rhs(self, stacked: np.ndarray, P: int) -> np.ndarray | float:
        """The uncovered triangles' part of the right-hand side for the stacked source
        gradients of the triangles :attr:`reads` (3 len(reads), 3P) in P poses: (n, 3P), or
        0 when every triangle is covered. One solve per pose, so a pose's result does not
        depend on the others."""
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

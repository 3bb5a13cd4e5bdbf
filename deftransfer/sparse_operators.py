"""Sparse operators both solves share.

Deformation gradients are linear in the deformed vertex positions (paper Sec. 3),
so with ``X`` the stacked unknown positions (one row per point, columns x, y, z)
the transposed gradients of all triangles are ``G @ X``: row ``3 i + r`` of
``G @ X`` is row ``r`` of ``T_i^T``. Energies over gradients then become sums of
squares of ``G @ X - B``, with the same matrix for the three coordinates.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def frame_operator(F: np.ndarray, inverse_frames: np.ndarray, n: int) -> sp.csr_matrix:
    """Gradients from vertices and fourth vertices: (3m, n + m), rows ``T_i^T``.

    Unknown ``j < n`` is vertex ``j``; unknown ``n + i`` is the fourth vertex of
    triangle ``i`` (paper Eq. 1). With ``W = V_i^-1`` and ``a, b, c, d`` the
    triangle's points, ``T_i^T = W^T [b - a; c - a; d - a]``.

    Parameters
    ----------
    F : (m, 3) int array
    inverse_frames : (m, 3, 3) float array
        ``V_i^-1`` of the reference frames.
    n : int
        Number of vertices.
    """
    m = len(F)
    W = inverse_frames
    # Coefficient of b, c, d in row r is W[0, r], W[1, r], W[2, r]; of a minus their sum.
    coef = np.empty((m, 3, 4))
    coef[:, :, 1:] = np.transpose(W, (0, 2, 1))
    coef[:, :, 0] = -coef[:, :, 1:].sum(axis=2)
    cols = np.empty((m, 3, 4), np.int64)
    cols[:, :, :3] = F[:, None, :]
    cols[:, :, 3] = (n + np.arange(m))[:, None]
    rows = np.repeat(np.arange(3 * m), 4)
    return sp.csr_matrix(
        (coef.ravel(), (rows, cols.ravel())), shape=(3 * m, n + m)
    )


def gradient_operator(F: np.ndarray, inverse_frames: np.ndarray, n: int) -> sp.csr_matrix:
    """Tangential gradients from vertices alone: (3m, n).

    :func:`frame_operator` with the fourth vertices eliminated. In the transfer
    energy each fourth vertex appears in one triangle's term only, so minimising
    over it removes the normal component of that term exactly; what remains is
    ``T_i^T = W^T [b - a; c - a; 0]`` (the first two rows of ``W`` are orthogonal to
    the normal, so no projection is needed on this side). Same minimiser, a third
    of the unknowns.
    """
    m = len(F)
    W = inverse_frames
    coef = np.empty((m, 3, 3))
    coef[:, :, 1:] = np.transpose(W[:, :2, :], (0, 2, 1))
    coef[:, :, 0] = -coef[:, :, 1:].sum(axis=2)
    cols = np.broadcast_to(F[:, None, :], (m, 3, 3))
    rows = np.repeat(np.arange(3 * m), 3)
    return sp.csr_matrix((coef.ravel(), (rows, cols.ravel())), shape=(3 * m, n))


def frame_gradient_operator(inverse_frames: np.ndarray) -> sp.csr_matrix:
    """Transposed gradients from frame columns: (3m, 3m), block ``i`` is ``W_i^T``.

    With ``E`` the stacked columns ``[b - a; c - a; d - a]`` of each triangle's
    deformed frame (:func:`deftransfer.geometry.frame_columns`, one row per column),
    ``frame_gradient_operator(W) @ E`` holds the rows of ``T_i^T = (Ṽ_i W_i)^T``
    (paper Eq. 3), ordered as :func:`stacked_transposes` orders them.

    Parameters
    ----------
    inverse_frames : (m, 3, 3) float array
        ``W_i = V_i^-1`` of the reference frames.
    """
    m = len(inverse_frames)
    # Entry (3 i + r, 3 i + j) is W_i[j, r].
    rows = np.broadcast_to((3 * np.arange(m))[:, None, None] + np.arange(3)[:, None], (m, 3, 3))
    cols = np.broadcast_to((3 * np.arange(m))[:, None, None] + np.arange(3), (m, 3, 3))
    vals = np.transpose(inverse_frames, (0, 2, 1))
    return sp.csr_matrix((vals.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * m, 3 * m))


def stacked_transposes(T: np.ndarray) -> np.ndarray:
    """(m, 3, 3) matrices -> (3m, 3) rows of their transposes, matching the operators."""
    return np.transpose(T, (0, 2, 1)).reshape(-1, 3)


def pair_laplacian(pairs: np.ndarray, m: int) -> sp.csr_matrix:
    """``D^T D`` for the difference operator ``D`` of the pairs: (m, m) graph Laplacian."""
    k = len(pairs)
    D = sp.csr_matrix(
        (np.r_[np.ones(k), -np.ones(k)], (np.r_[np.arange(k), np.arange(k)], pairs.T.ravel())),
        shape=(k, m),
    )
    return (D.T @ D).tocsr()


def expand3(M: sp.spmatrix) -> sp.csr_matrix:
    """``M ⊗ I_3``: an operator on triangles applied to each of their three rows."""
    return sp.kron(M, sp.identity(3), format="csr")

"""Sparse symmetric positive definite factorisations behind one small interface.

Two backends: scipy's SuperLU (``splu``, always there; the design card's LU) and
CHOLMOD through scikit-sparse (optional, faster, and able to reuse its symbolic
analysis when only the values of a matrix change).
"""

from __future__ import annotations

import importlib.util

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from .errors import ConfigError, SolverError


def cholmod_available() -> bool:
    """True if scikit-sparse's CHOLMOD can be imported."""
    return importlib.util.find_spec("sksparse") is not None


def resolve_backend(name: str) -> str:
    """``"auto"`` -> ``"cholmod"`` when importable, else ``"splu"``; checks the others.

    Raises
    ------
    ConfigError
        ``"cholmod"`` asked for but scikit-sparse is not installed.
    """
    if name == "auto":
        return "cholmod" if cholmod_available() else "splu"
    if name == "cholmod" and not cholmod_available():
        raise ConfigError(
            "solver cholmod: scikit-sparse is not installed; "
            "run pip install -e \".[cholmod]\" (needs libsuitesparse-dev) or use --solver splu"
        )
    if name not in ("splu", "cholmod"):
        raise ConfigError(f"solver {name!r}: expected auto, splu or cholmod")
    return name


class Factor:
    """A factorised SPD matrix: ``factor.solve(B)`` solves ``M X = B``.

    Parameters
    ----------
    M : (n, n) sparse matrix
        Symmetric positive definite.
    backend : {"auto", "splu", "cholmod"}

    Notes
    -----
    :meth:`refactor` takes a matrix with the same sparsity pattern: CHOLMOD then
    reuses its fill-reducing ordering and symbolic analysis.
    """

    def __init__(self, M: sp.spmatrix, backend: str = "auto") -> None:
        self.backend = resolve_backend(backend)
        self.shape = M.shape
        self._chol = None
        self._lu = None
        self._perm: np.ndarray | None = None
        self._lu_permuted = False
        self.refactor(M)

    def refactor(self, M: sp.spmatrix) -> None:
        """Factorise a new matrix with the same sparsity pattern."""
        M = sp.csc_matrix(M, dtype=np.float64)
        if M.shape != self.shape:
            raise ValueError(f"matrix shape {M.shape} differs from {self.shape}")
        try:
            if self.backend == "cholmod":
                self._cholmod(M)
            else:
                self._splu(M)
        except RuntimeError as err:  # SuperLU: "Factor is exactly singular"
            raise SolverError(f"the system is singular ({err})") from err

    def _cholmod(self, M: sp.csc_matrix) -> None:
        from sksparse.cholmod import CholmodNotPositiveDefiniteError, analyze

        try:
            if self._chol is None:
                # Simplicial beats supernodal here: with one BLAS thread the
                # supernodal kernels cost 2.8x more on the horse's 25k unknowns.
                self._chol = analyze(M, mode="simplicial")
            self._chol.cholesky_inplace(M)
        except CholmodNotPositiveDefiniteError as err:
            raise SolverError(f"the system is singular ({err})") from err

    def _splu(self, M: sp.csc_matrix) -> None:
        # SPD: no pivoting (diag_pivot_thresh=0) keeps the symmetric ordering. SuperLU
        # cannot reuse a symbolic factorisation, but its ordering can be: a refactor
        # permutes the matrix itself and asks for no ordering (a third faster).
        opts = {"diag_pivot_thresh": 0.0, "options": {"SymmetricMode": True}}
        if self._perm is None:
            self._lu = splu(M, permc_spec="MMD_AT_PLUS_A", **opts)
            self._perm = np.argsort(self._lu.perm_c)
            self._lu_permuted = False
        else:
            p = self._perm
            self._lu = splu(M[p][:, p].tocsc(), permc_spec="NATURAL", **opts)
            self._lu_permuted = True

    def solve(self, B: np.ndarray) -> np.ndarray:
        """Solve ``M X = B`` for ``B`` of shape (n,) or (n, k)."""
        B = np.asarray(B, np.float64)
        if self.backend == "cholmod":
            X = self._chol(B)
        elif self._lu_permuted:
            X = np.empty_like(B)
            X[self._perm] = self._lu.solve(np.asfortranarray(B[self._perm]))
        else:
            X = self._lu.solve(np.asfortranarray(B))
        if not np.isfinite(X).all():
            raise SolverError("the linear solve produced non-finite values (singular system)")
        return X

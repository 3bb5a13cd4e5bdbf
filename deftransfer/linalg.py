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


class FixedSolver:
    """Minimise ``x^T Q x / 2 - x^T b`` with some unknowns known: factor once, solve many.

    The known unknowns are eliminated exactly (not penalised): with ``f`` the free
    and ``k`` the known ones, ``Q_ff x_f = b_f - Q_fk x_k``. The factorisation of
    ``Q_ff`` depends only on which unknowns are known, not on their values, so a
    fixed set serves every right-hand side (markers, anchors, pose constraints).

    Parameters
    ----------
    Q : (n, n) sparse matrix
        Symmetric; positive definite on the free unknowns.
    known : (k,) int array
        Indices of the known unknowns (repeats are ignored).
    backend : {"auto", "splu", "cholmod"}
    active : (n,) bool array, optional
        Unknowns that take part; the others (e.g. vertices in no triangle) are
        neither solved nor fixed and come back as zero. Default: all.
    diagonal : (n,) float array, optional
        Added to the diagonal of ``Q`` before factorising (see :meth:`refactor`).
    """

    def __init__(
        self,
        Q: sp.spmatrix,
        known: np.ndarray,
        *,
        backend: str = "auto",
        active: np.ndarray | None = None,
        diagonal: np.ndarray | None = None,
    ) -> None:
        Q = sp.csr_matrix(Q, dtype=np.float64)
        n = Q.shape[0]
        self.n = n
        is_known = np.zeros(n, bool)
        is_known[np.asarray(known, np.int64).ravel()] = True
        active = np.ones(n, bool) if active is None else np.asarray(active, bool)
        self.known = np.flatnonzero(is_known & active)
        self.free = np.flatnonzero(~is_known & active)
        self._Q_ff = Q[self.free][:, self.free].tocsc()
        self._Q_ff.sort_indices()
        self._Q_fk = Q[self.free][:, self.known].tocsr()
        self._diag = _diagonal_positions(self._Q_ff)
        self.factor: Factor | None = None
        self._backend = backend
        self.refactor(diagonal)

    @property
    def backend(self) -> str:
        return self.factor.backend if self.factor else resolve_backend(self._backend)

    def refactor(self, diagonal: np.ndarray | None = None) -> None:
        """Factorise ``Q + diag(diagonal)`` (restricted to the free unknowns) anew.

        The pattern does not change, so a backend that can reuse its symbolic
        analysis does (the correspondence's closest-point weights change only
        the diagonal).
        """
        M = self._Q_ff
        if diagonal is not None:
            M = M.copy()
            M.data[self._diag] += np.asarray(diagonal, np.float64)[self.free]
        if not len(self.free):
            return
        if self.factor is None:
            self.factor = Factor(M, self._backend)
        else:
            self.factor.refactor(M)

    def solve(self, rhs: np.ndarray, values: np.ndarray | None = None) -> np.ndarray:
        """All unknowns ``x`` (n, ...) for ``b = rhs`` (n, ...) and ``x[known] = values``.

        ``values`` has one row per known unknown, in the order of :attr:`known`
        (sorted). Rows of ``rhs`` that are known or inactive are ignored.
        """
        rhs = np.asarray(rhs, np.float64)
        X = np.zeros(rhs.shape)
        b = rhs[self.free]
        if len(self.known):
            fixed = np.asarray(values, np.float64)
            if values is None or fixed.shape != (len(self.known),) + rhs.shape[1:]:
                raise ValueError(f"{len(self.known)} known unknowns need values of shape "
                                 f"{(len(self.known),) + rhs.shape[1:]}")
            X[self.known] = fixed
            b = b - (self._Q_fk @ fixed.reshape(len(self.known), -1)).reshape(b.shape)
        if len(self.free):
            X[self.free] = self.factor.solve(b)
        return X


def _diagonal_positions(M: sp.csc_matrix) -> np.ndarray:
    """Index into ``M.data`` of the diagonal entries of a square CSC matrix (every
    column must have one: an unknown in no equation makes the system singular)."""
    n = M.shape[0]
    cols = np.repeat(np.arange(n), np.diff(M.indptr))
    pos = np.flatnonzero(M.indices == cols)
    if len(pos) != n:
        raise SolverError("a free unknown takes part in no equation (singular system)")
    return pos

"""The sparse factorisations behind :class:`deftransfer.linalg.Factor`, one class each.

Each is built from the first matrix (its pattern), then ``factorise(data)`` takes the
values of any matrix of that pattern and ``solve(B)`` solves for B of shape (n, k).
Those that know their fill-reducing order say it by ``ordering()``. Which to use, and
their figures, are :mod:`deftransfer.linalg`'s.
"""

from __future__ import annotations

import contextlib
import os

import numpy as np
import scipy.sparse as sp


def entry_columns(M: sp.csc_matrix) -> np.ndarray:
    """The column of each stored entry of a CSC matrix (its ``indices`` are the rows)."""
    return np.repeat(np.arange(M.shape[1], dtype=M.indices.dtype), np.diff(M.indptr))


class _SuperLU:
    """SuperLU without pivoting (SPD: the symmetric ordering stays) on ``P M P^T``.

    The ordering is computed once: SuperLU's own minimum degree (taken from the
    first factorisation) or METIS nested dissection. Every factorisation after it
    asks SuperLU for no ordering, and the permuted matrix's values are gathered
    through an index map of the pattern.
    """

    _OPTIONS = {"diag_pivot_thresh": 0.0, "options": {"SymmetricMode": True}}

    def __init__(self, M: sp.csc_matrix, ordering: str) -> None:
        self._pattern = (M.indices, M.indptr)
        self._shape = M.shape
        self._lu = None
        self._unpermuted = None
        self._perm: np.ndarray | None = None
        if ordering == "metis":
            self._set_permutation(_metis_ordering(M))
        elif ordering == "natural":
            self._set_permutation(np.arange(M.shape[0]))

    def ordering(self) -> np.ndarray | None:
        return self._perm

    def _set_permutation(self, perm: np.ndarray) -> None:
        indices, indptr = self._pattern
        self._perm = perm
        # Where each value of P M P^T comes from in M.data.
        positions = sp.csc_matrix((np.arange(1, len(indices) + 1, dtype=np.float64), indices,
                                   indptr), shape=self._shape)
        P = positions[perm][:, perm].tocsc()
        P.sort_indices()
        self._gather = P.data.astype(np.int64) - 1
        self._permuted_pattern = (P.indices, P.indptr)

    def factorise(self, data: np.ndarray) -> None:
        from scipy.sparse.linalg import splu

        self._lu = self._unpermuted = None  # free the old factor before the new one
        if self._perm is None:  # first factorisation: SuperLU's ordering, kept
            M = sp.csc_matrix((data, *self._pattern), shape=self._shape)
            lu = splu(M, permc_spec="MMD_AT_PLUS_A", **self._OPTIONS)
            self._set_permutation(np.argsort(lu.perm_c))
            self._unpermuted = lu
            return
        Mp = sp.csc_matrix((data[self._gather], *self._permuted_pattern), shape=self._shape)
        self._lu = splu(Mp, permc_spec="NATURAL", **self._OPTIONS)

    def solve(self, B: np.ndarray) -> np.ndarray:
        if self._unpermuted is not None:
            return self._unpermuted.solve(np.asfortranarray(B))
        buffer = np.empty(B.shape, order="F")
        np.take(B, self._perm, axis=0, out=buffer)
        Y = self._lu.solve(buffer)  # SuperLU solves a copy of its argument
        buffer[self._perm] = Y
        return buffer


class _QDLDL:
    """qdldl's LDLᵀ (AMD ordering) of the upper triangle; ``update`` refactorises
    numerically on the symbolic analysis of the first matrix."""

    def __init__(self, M: sp.csc_matrix) -> None:
        self._upper = np.flatnonzero(M.indices <= entry_columns(M))
        U = sp.triu(M, format="csc")
        U.sort_indices()
        self._U = U
        self._solver = None

    def factorise(self, data: np.ndarray) -> None:
        import qdldl

        self._U.data = data[self._upper]
        if self._solver is None:
            self._solver = qdldl.Solver(self._U, upper=True)
        else:
            self._solver.update(self._U, upper=True)

    def solve(self, B: np.ndarray) -> np.ndarray:
        X = np.empty_like(B)
        for j in range(B.shape[1]):  # qdldl solves one right-hand side at a time
            X[:, j] = self._solver.solve(B[:, j])
        return X


class _Cholespy:
    """cholespy's CHOLMOD: no refactorisation, so every matrix is analysed anew."""

    def __init__(self, M: sp.csc_matrix) -> None:
        self._indptr = M.indptr.astype(np.int32)
        self._indices = M.indices.astype(np.int32)
        self._solver = None
        self._n = M.shape[0]

    def factorise(self, data: np.ndarray) -> None:
        from cholespy import CholeskySolverD, MatrixType

        self._solver = None
        self._solver = CholeskySolverD(self._n, self._indptr, self._indices,
                                       np.ascontiguousarray(data), MatrixType.CSC)

    def solve(self, B: np.ndarray) -> np.ndarray:
        B = np.ascontiguousarray(B)
        X = np.empty_like(B)
        self._solver.solve(B, X)
        return X


class _Cholmod:
    """scikit-sparse's CHOLMOD: one symbolic analysis (ordering, supernodes), then
    numeric factorisations in place."""

    def __init__(self, M: sp.csc_matrix, mode: str, ordering: str = "default") -> None:
        from sksparse.cholmod import analyze

        self._pattern = (M.indices, M.indptr)
        self._shape = M.shape
        self._factor = analyze(M, mode=mode, ordering_method=ordering)

    def ordering(self) -> np.ndarray:
        return self._factor.P()

    def factorise(self, data: np.ndarray) -> None:
        from sksparse.cholmod import CholmodNotPositiveDefiniteError

        M = sp.csc_matrix((data, *self._pattern), shape=self._shape)
        try:
            self._factor.cholesky_inplace(M)
        except CholmodNotPositiveDefiniteError as err:
            raise ValueError(str(err)) from err

    def solve(self, B: np.ndarray) -> np.ndarray:
        return self._factor(B)


class _CvxoptCholmod:
    """cvxopt's CHOLMOD on the lower triangle: the symbolic analysis of the first
    matrix (CHOLMOD's own ordering and mode), then numeric factorisations in place
    with the values swapped in (cvxopt keeps explicit zeros, so the pattern stays)."""

    def __init__(self, M: sp.csc_matrix) -> None:
        from cvxopt import matrix, spmatrix

        rows, cols = M.indices, entry_columns(M)
        self._lower = np.flatnonzero(rows >= cols)  # CSC order is cvxopt's order
        self._A = spmatrix(matrix(M.data[self._lower]), matrix(rows[self._lower].astype(np.int64)),
                           matrix(cols[self._lower].astype(np.int64)), M.shape)
        self._symbolic = None

    def factorise(self, data: np.ndarray) -> None:
        from cvxopt import cholmod, matrix

        self._A.V = matrix(np.ascontiguousarray(data[self._lower]))
        if self._symbolic is None:
            self._symbolic = cholmod.symbolic(self._A, uplo="L")
        try:
            cholmod.numeric(self._A, self._symbolic)
        except ArithmeticError as err:  # cvxopt's "not positive definite"
            raise ValueError(f"CHOLMOD stopped at column {err}") from err

    def solve(self, B: np.ndarray) -> np.ndarray:
        from cvxopt import cholmod, matrix

        X = matrix(np.asfortranarray(B))
        cholmod.solve(self._symbolic, X)
        return np.array(X).reshape(B.shape)


class _Pardiso:
    """MKL PARDISO (pypardiso) for a real SPD matrix (mtype 2) given by its upper triangle
    in CSR: the analysis of the first matrix (phase 11: PARDISO's METIS ordering and
    symbolic factorisation), then numeric factorisations on it (22) and solves (33)."""

    def __init__(self, M: sp.csc_matrix) -> None:
        from pypardiso import PyPardisoSolver, ps

        # Where each value of triu(M), in CSR order, comes from in M.data.
        positions = sp.csc_matrix((np.arange(1, len(M.indices) + 1, dtype=np.float64),
                                   M.indices, M.indptr), shape=M.shape)
        U = sp.triu(positions, format="csr")
        U.sort_indices()
        self._gather = U.data.astype(np.int64) - 1
        self._U = U
        _keep_mkl_rt(ps)  # (the solver pypardiso made on import: it found the library)
        self._solver = PyPardisoSolver(mtype=2)
        self._analysed = False

    def _run(self, phase: int, B: np.ndarray) -> np.ndarray:
        from pypardiso.pardiso_wrapper import PyPardisoError

        self._solver.set_phase(phase)
        try:
            # pypardiso's own solve() runs analysis and factorisation again (phase 13)
            # for a matrix it has not factorised; this runs the one phase asked for.
            return self._solver._call_pardiso(self._U, np.asfortranarray(B))
        except PyPardisoError as err:  # -4: a zero pivot (not positive definite)
            raise ValueError(str(err)) from err

    def factorise(self, data: np.ndarray) -> None:
        self._U.data = np.ascontiguousarray(data[self._gather])
        no_rhs = np.zeros((self._U.shape[0], 1))
        if not self._analysed:
            self._run(11, no_rhs)
            self._analysed = True
        self._run(22, no_rhs)

    def solve(self, B: np.ndarray) -> np.ndarray:
        return self._run(33, B)

    def __del__(self) -> None:
        # PARDISO's factor lives in MKL's memory until it is released (phase -1).
        with contextlib.suppress(Exception):
            self._solver.free_memory(everything=True)


def _keep_mkl_rt(solver) -> None:
    """Name the MKL runtime ``solver`` loaded in ``PYPARDISO_MKL_RT`` (pypardiso's own
    setting for where it is), unless it is set: each PyPardisoSolver otherwise looks for
    it again, through ``find_library`` (a subprocess) and then a recursive glob of
    ``sys.prefix`` (all of site-packages): 0.5 CPU-s for every factor made in our venv.
    The next ones load the same library by its path. (Children, which inherit it, skip
    the search too.)"""
    name = getattr(getattr(solver, "libmkl", None), "_name", None)
    if name:
        os.environ.setdefault("PYPARDISO_MKL_RT", name)


def _metis_ordering(M: sp.csc_matrix) -> np.ndarray:
    """METIS nested-dissection fill-reducing ordering of the symmetric pattern of M
    (deterministic: METIS seeds its own generator)."""
    import pymetis

    n = M.shape[0]
    rows, cols = M.indices, entry_columns(M)
    off = rows != cols
    # The pattern is symmetric (SPD), so its columns are the adjacency lists.
    counts = np.bincount(cols[off], minlength=n)
    starts = np.r_[0, np.cumsum(counts)]
    perm, _ = pymetis.nested_dissection(
        pymetis.CSRAdjacency(adj_starts=starts, adjacent=rows[off])
    )
    return np.asarray(perm, np.int64)


#: Backends that tell their ordering (:attr:`deftransfer.linalg.Factor.ordering`) and
#: can factorise a matrix in the order given (``Factor(..., ordered=True)``).
ORDERED_BACKENDS = ("splu", "splu-metis", "cholmod", "cholmod-supernodal",
                    "cholmod-simplicial")

#: ... and how they factorise in the given order: a sub-block of a factorised matrix
#: has a thinner factor than the whole, so CHOLMOD's simplicial mode (the ICT head's
#: shapes: 15 ms a block against 28 supernodal).
ORDERED = {
    "splu": lambda M: _SuperLU(M, "natural"),
    "cholmod": lambda M: _Cholmod(M, "simplicial", "natural"),
}

#: The backends of :data:`ORDERED_BACKENDS` whose ordered factorisation reads only the
#: lower triangle of its matrix (CHOLMOD's, as scikit-sparse gives it): a block for them
#: can be cut as its lower triangle alone (``Factor(..., lower=True)``), half the entries
#: to cut and to analyse, and the same factor bit for bit.
LOWER_BACKENDS = ("cholmod", "cholmod-supernodal", "cholmod-simplicial")

IMPLEMENTATIONS = {
    "cvxopt": _CvxoptCholmod,
    "splu": lambda M: _SuperLU(M, "mmd"),
    "splu-metis": lambda M: _SuperLU(M, "metis"),
    "qdldl": _QDLDL,
    "cholespy": _Cholespy,
    "pardiso": _Pardiso,
    "cholmod": lambda M: _Cholmod(M, "auto"),
    "cholmod-supernodal": lambda M: _Cholmod(M, "supernodal"),
    "cholmod-simplicial": lambda M: _Cholmod(M, "simplicial"),
}

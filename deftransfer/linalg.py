"""Sparse symmetric positive definite factorisations behind one small interface.

:class:`Factor` factorises a matrix once and refactorises matrices with the same
sparsity pattern, reusing whatever each backend can (the fill-reducing ordering,
the symbolic analysis, the index maps of the pattern). Backends (``solver``):

``splu``
    SciPy's SuperLU with its own ordering (minimum degree on ``A + A^T``). Always
    there; its ordering fills badly past ~100k unknowns (502 s for the 701k-triangle
    camel's 350k unknowns).
``splu-metis``
    SuperLU on the matrix symmetrically permuted by a METIS nested-dissection
    ordering (``pymetis``, a wheel), computed once. The default without CHOLMOD for
    matrices of :data:`METIS_MIN_SIZE` unknowns or more (:data:`METIS_REFACTOR_MIN_SIZE`
    for one refactorised again and again): 4 s for the same 350k.
``qdldl``
    LDLᵀ with AMD (``qdldl``, a wheel); numeric refactorisation on the fixed pattern.
``cholespy``
    CHOLMOD in a wheel (``cholespy``); it cannot refactorise, so each matrix is
    analysed again.
``cvxopt``
    CHOLMOD as cvxopt's wheels bundle it (with their own OpenBLAS): one symbolic
    analysis (CHOLMOD's ordering, supernodal or simplicial chosen by CHOLMOD), then
    numeric refactorisations in place. The fastest here by far: 1.9 s against
    SuperLU's 6.4 s for the 404k unknowns of the 269k-triangle horse's
    correspondence, 0.05 s against 0.26 s for the 16.8k-triangle horse's.
``pardiso``
    MKL PARDISO through ``pypardiso`` (the ``pardiso`` extra; x86-64 only; MKL is
    under Intel's own licences, not an open-source one): LLᵀ of the upper triangle on
    PARDISO's METIS ordering, one analysis, then numeric refactorisations. 4x faster
    than SuperLU on METIS to refactorise the bench matrices, its solves 2-3x slower.
``cholmod``, ``cholmod-supernodal``, ``cholmod-simplicial``
    CHOLMOD through scikit-sparse (needs SuiteSparse to build). ``cholmod`` lets
    CHOLMOD choose supernodal or simplicial from the matrix (its flops per
    nonzero of the factor), which picked the faster mode on every matrix measured.

``auto`` takes ``cvxopt`` when it is importable, else scikit-sparse's CHOLMOD, else
``pardiso`` (not for many right-hand sides), else ``splu-metis`` for large matrices when
pymetis is, else ``splu``. The README's
performance section has the figures.

:meth:`FixedSolver.refactor` with ``lazily`` keeps the factorisation it has and lets the
next :meth:`FixedSolver.solve` given a ``start`` run :func:`preconditioned_cg` with it:
warm-started conjugate gradients, for a matrix close to the factorised one (the
correspondence's later closest-point steps). PCG that has not converged in
:data:`PCG_MAX_ITERATIONS` falls back to a fresh factorisation.
"""

from __future__ import annotations

import importlib.util

import numpy as np
import scipy.sparse as sp

from .backends import (
    IMPLEMENTATIONS,
    LOWER_BACKENDS,
    ORDERED,
    ORDERED_BACKENDS,
    entry_columns,
)
from .errors import ConfigError, SolverError
from .settings import PCG_MAX_ITERATIONS, PCG_RTOL
from .settings import SOLVERS as BACKENDS

#: ``auto`` orders with METIS from this many unknowns: below it SuperLU's own
#: ordering is as good and METIS's run costs more than it saves (0.13 s of ordering
#: for a 0.08 s factorisation of the camel's 22k unknowns).
METIS_MIN_SIZE = 50_000

#: ... and from this many for a matrix refactorised on one pattern (the correspondence's
#: closest-point steps), where the one ordering serves every factorisation: the
#: 16.8k-triangle horse's 25k unknowns refactorise in 0.12-0.14 s instead of 0.19 s
#: (0.1 s more for the ordering; the cat's 21.6k: 0.09-0.10 against 0.13-0.14 s).
METIS_REFACTOR_MIN_SIZE = 20_000

#: The Python module each optional backend imports, and how to install it.
_NEEDS = {
    "cvxopt": ("cvxopt", "pip install cvxopt"),
    "splu-metis": ("pymetis", "pip install pymetis"),
    "qdldl": ("qdldl", "pip install qdldl"),
    "cholespy": ("cholespy", "pip install cholespy"),
    "pardiso": ("pypardiso", 'pip install "deftransfer[pardiso]"'),
    "cholmod": ("sksparse", "pip install -e \".[cholmod]\" (needs libsuitesparse-dev)"),
}


def _module_of(name: str) -> str | None:
    need = _NEEDS.get("cholmod" if name.startswith("cholmod") else name)
    return need[0] if need else None


def backend_available(name: str) -> bool:
    """True if backend ``name`` (one of :data:`BACKENDS`) can be used here."""
    module = _module_of(name)
    return module is None or importlib.util.find_spec(module) is not None


def cholmod_available() -> bool:
    """True if scikit-sparse's CHOLMOD can be imported."""
    return backend_available("cholmod")


def resolve_backend(name: str, n: int | None = None, *, many_solves: bool = False,
                    refactors: bool = False) -> str:
    """The backend that ``name`` means for an ``n``-unknown matrix.

    ``"auto"`` -> ``"cvxopt"`` when cvxopt is importable, else ``"cholmod"`` when
    scikit-sparse is, else ``"pardiso"`` when pypardiso is, else ``"splu-metis"`` when
    pymetis is and ``n`` is at least :data:`METIS_MIN_SIZE` (or not given), else
    ``"splu"``. With ``many_solves`` (a factorisation that serves many right-hand
    sides, like the transfer's poses) scikit-sparse's ``"cholmod"`` comes first: cvxopt
    solves one column at a time, 1.5x slower per pose on the camel and 2.5x on the
    701k-triangle camel; and ``"pardiso"`` is not taken (its solves are 2-3x slower than
    SuperLU's). With ``refactors`` (a matrix factorised again and again on one pattern)
    METIS orders from :data:`METIS_REFACTOR_MIN_SIZE` unknowns. Any other name is checked
    and returned.

    Raises
    ------
    ConfigError
        An unknown name, or a backend whose package is not installed.
    """
    if name not in BACKENDS:
        raise ConfigError(f"solver {name!r}: expected one of {', '.join(BACKENDS)}")
    if name == "auto":
        order = ("cholmod", "cvxopt") if many_solves else ("cvxopt", "cholmod", "pardiso")
        for fast in order:
            if backend_available(fast):
                return fast
        least = METIS_REFACTOR_MIN_SIZE if refactors else METIS_MIN_SIZE
        if backend_available("splu-metis") and (n is None or n >= least):
            return "splu-metis"
        return "splu"
    if not backend_available(name):
        module, install = _NEEDS["cholmod" if name.startswith("cholmod") else name]
        raise ConfigError(
            f"solver {name}: the Python package {module} is not installed; run {install}, "
            "or use --solver auto (SciPy's SuperLU is always there)"
        )
    return name


class Factor:
    """A factorised SPD matrix: ``factor.solve(B)`` solves ``M X = B``.

    Parameters
    ----------
    M : (n, n) sparse matrix
        Symmetric positive definite.
    backend : str
        One of :data:`BACKENDS`; ``backend`` then holds the one used.
    many_solves : bool
        The factorisation will serve many right-hand sides (see :func:`resolve_backend`).
    ordered : bool
        ``M`` is already in a fill-reducing order (a sub-block of a matrix in the order
        another factorisation chose, :attr:`ordering`): the backends of
        :data:`ORDERED_BACKENDS` then factorise it as it is, without an ordering step.
    lower : bool
        ``M`` holds only its lower triangle (with ``ordered``, for the backends of
        :data:`LOWER_BACKENDS`, which read no more): half the entries to cut and to
        analyse, the same factor bit for bit.

    Attributes
    ----------
    ordering : (n,) int array or None
        The fill-reducing order the backend factorised ``M`` in (``M[o][:, o]`` was
        factorised), where the backend tells it (:data:`ORDERED_BACKENDS`).

    Notes
    -----
    :meth:`refactor` takes a matrix with the same sparsity pattern and reuses the
    backend's ordering and symbolic analysis (all but ``cholespy``'s).
    """

    def __init__(self, M: sp.spmatrix, backend: str = "auto", *,
                 many_solves: bool = False, ordered: bool = False, lower: bool = False) -> None:
        M = _canonical(M)
        self.shape = M.shape
        self.backend = resolve_backend(backend, M.shape[0], many_solves=many_solves)
        if lower and not (ordered and self.backend in LOWER_BACKENDS):
            raise ValueError(f"the {self.backend} backend needs the whole matrix, not its "
                             "lower triangle")
        self._indptr, self._indices = M.indptr, M.indices
        if ordered and self.backend in ORDERED_BACKENDS:
            self._impl = ORDERED[self.backend.split("-")[0]](M)
        else:
            self._impl = IMPLEMENTATIONS[self.backend](M)
        self._factorise(M)

    @property
    def ordering(self) -> np.ndarray | None:
        return self._impl.ordering() if hasattr(self._impl, "ordering") else None

    def refactor(self, M: sp.spmatrix) -> None:
        """Factorise a new matrix with the same sparsity pattern."""
        M = _canonical(M)
        if M.shape != self.shape:
            raise ValueError(f"matrix shape {M.shape} differs from {self.shape}")
        if not (np.array_equal(M.indptr, self._indptr)
                and np.array_equal(M.indices, self._indices)):
            raise ValueError("the matrix's sparsity pattern differs from the factorised one")
        self._factorise(M)

    def _factorise(self, M: sp.csc_matrix) -> None:
        try:
            self._impl.factorise(M.data)
        except (RuntimeError, ValueError) as err:  # each backend's "not positive definite"
            raise SolverError(f"the system is singular or not positive definite ({err})") \
                from err

    def solve(self, B: np.ndarray) -> np.ndarray:
        """Solve ``M X = B`` for ``B`` of shape (n,) or (n, k)."""
        B = np.asarray(B, np.float64)
        if B.shape[:1] != self.shape[:1]:
            raise ValueError(f"right-hand side of shape {B.shape} for a {self.shape} matrix")
        X = self._impl.solve(B.reshape(len(B), -1)).reshape(B.shape)
        if not np.isfinite(X).all():
            raise SolverError("the linear solve produced non-finite values (singular system)")
        return X


def _canonical(M: sp.spmatrix) -> sp.csc_matrix:
    """CSC float64 with sorted, unique indices (the form patterns are compared in)."""
    M = sp.csc_matrix(M, dtype=np.float64)
    if M.shape[0] != M.shape[1]:
        raise ValueError(f"expected a square matrix, got shape {M.shape}")
    if not M.has_canonical_format:
        M = M.copy()
        M.sum_duplicates()
    return M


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
    backend : str
        One of :data:`BACKENDS`.
    active : (n,) bool array, optional
        Unknowns that take part; the others (e.g. vertices in no triangle) are
        neither solved nor fixed and come back as zero. Default: all.
    diagonal : (n,) float array, optional
        Added to the diagonal of ``Q`` before factorising (see :meth:`refactor`).
    many_solves : bool
        Each factorisation will serve many right-hand sides (see :func:`resolve_backend`).
    rank : (n,) int array, optional
        A fill-reducing order of all the unknowns (their places in it), such as
        :meth:`ranks` of a solver of the same ``Q`` with fewer known unknowns: the free
        unknowns are factorised in this order, without an ordering step of their own
        (backends of :data:`ORDERED_BACKENDS`). The result is the same to round-off.
    blocks : OrderedBlocks, optional
        ``Q`` already in such an order (:class:`OrderedBlocks` of ``Q``, ``rank`` and
        ``active``): the free block is cut from it by masks, with no sparse indexing
        (for many known sets of one matrix); it stands for ``Q``, ``rank`` and
        ``active``, and the result is the same bit for bit. For a backend of
        :data:`LOWER_BACKENDS` only the block's lower triangle is cut (and a lazy
        :meth:`refactor` factorises at once: PCG needs the whole block).

    Notes
    -----
    Known sets that change from solve to solve (the still vertices of blendshapes) each
    need a factorisation of their free block. With the first solver's :meth:`ranks`
    that costs only the block's numeric factorisation: CHOLMOD's ordering and analysis
    of a new block cost as much again (the ICT head's shapes: 15 instead of 32 ms).
    Sharing more than the order (pieces' factors, the base factor's untouched columns, a
    supernodal CHOLMOD, a nested-dissection order) measured no cheaper: docs/benchmarks.md,
    "Blendshapes on a whole head".
    """

    def __init__(
        self,
        Q: sp.spmatrix,
        known: np.ndarray,
        *,
        backend: str = "auto",
        active: np.ndarray | None = None,
        diagonal: np.ndarray | None = None,
        many_solves: bool = False,
        rank: np.ndarray | None = None,
        blocks: OrderedBlocks | None = None,
    ) -> None:
        if blocks is not None:
            Q, active = blocks.Q, blocks.active
        Q = sp.csr_matrix(Q, dtype=np.float64)
        n = Q.shape[0]
        self.n = n
        is_known = np.zeros(n, bool)
        is_known[np.asarray(known, np.int64).ravel()] = True
        active = np.ones(n, bool) if active is None else np.asarray(active, bool)
        self.known = np.flatnonzero(is_known & active)
        self._ordered = rank is not None or blocks is not None
        self._Q_fk = self._Q_touch = None
        #: The free block is held as its lower triangle (a block cut for a backend of
        #: :data:`LOWER_BACKENDS`).
        self._lower = False
        if blocks is not None:
            free = ~is_known & active
            self._lower = resolve_backend(backend, int(free.sum()),
                                          many_solves=many_solves) in LOWER_BACKENDS
            self.free, self._Q_ff, self._touch = blocks.block(free, lower=self._lower)
            # b_f - Q_fk x_k as (Q x)_f with x zero but on the known, over the rows of
            # the free unknowns that share an entry with a known one (the others' are 0).
            self._Q_touch = Q[self.free[self._touch]]
        else:
            self.free = np.flatnonzero(~is_known & active)
            if rank is not None:  # the free unknowns in the given order
                self.free = self.free[np.argsort(np.asarray(rank)[self.free], kind="stable")]
            self._Q_ff = Q[self.free][:, self.free].tocsc()
            self._Q_ff.sort_indices()
            self._Q_fk = Q[self.free][:, self.known].tocsr()
        self._diag = _diagonal_positions(self._Q_ff)
        self.factor: Factor | None = None
        self._backend = backend
        self._many_solves = many_solves
        self._pending: sp.csc_matrix | None = None  # the matrix a lazy refactor left
        #: PCG iterations of the last :meth:`solve` (None: it back-substituted a factor).
        self.iterations: int | None = None
        self.refactor(diagonal)

    def ranks(self) -> np.ndarray | None:
        """Every unknown's place in the order the factorisation used (the known and
        inactive ones after the free), for ``rank`` of another solver; None where the
        backend does not tell its order."""
        order = self.factor.ordering if self.factor else None
        if order is None:
            return None
        rank = np.full(self.n, self.n, np.int64)
        rank[self.free[order]] = np.arange(len(order))
        return rank

    @property
    def backend(self) -> str:
        if self.factor:
            return self.factor.backend
        return resolve_backend(self._backend, len(self.free), many_solves=self._many_solves)

    def refactor(self, diagonal: np.ndarray | None = None, *, lazily: bool = False) -> None:
        """Factorise ``Q + diag(diagonal)`` (restricted to the free unknowns) anew.

        The pattern does not change, so a backend that can reuse its symbolic
        analysis does (the correspondence's closest-point weights change only
        the diagonal). With ``lazily`` (and a factorisation to keep), the matrix is
        only stored: the next :meth:`solve` with a ``start`` solves it by
        :func:`preconditioned_cg`, the kept factorisation as preconditioner, and
        factorises it only if PCG does not converge.
        """
        M = self._Q_ff
        if diagonal is not None:
            M = M.copy()
            M.data[self._diag] += np.asarray(diagonal, np.float64)[self.free]
        if not len(self.free):
            return
        self._pending = None
        if self.factor is None:
            self.factor = Factor(M, self._backend, many_solves=self._many_solves,
                                 ordered=self._ordered, lower=self._lower)
        elif lazily and not self._lower:  # PCG multiplies by the whole block
            self._pending = M
        else:
            self.factor.refactor(M)

    def solve(self, rhs: np.ndarray, values: np.ndarray | None = None, *,
              start: np.ndarray | None = None) -> np.ndarray:
        """All unknowns ``x`` (n, ...) for ``b = rhs`` (n, ...) and ``x[known] = values``.

        ``values`` has one row per known unknown, in the order of :attr:`known`
        (sorted). Rows of ``rhs`` that are known or inactive are ignored. ``start``
        (n, ...), where PCG starts after a lazy :meth:`refactor` (e.g. the previous
        solution); without it the pending matrix is factorised.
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
            if self._Q_fk is not None:
                b = b - (self._Q_fk @ fixed.reshape(len(self.known), -1)).reshape(b.shape)
            else:  # each row's products in the same column order, plus exact zeros
                b[self._touch] -= (self._Q_touch @ X.reshape(self.n, -1)).reshape(
                    (len(self._touch),) + b.shape[1:])
        if len(self.free):
            X[self.free] = self._free_solution(b, None if start is None else start[self.free])
        return X

    def _free_solution(self, b: np.ndarray, start: np.ndarray | None) -> np.ndarray:
        self.iterations = None
        if self._pending is not None:
            if start is not None:
                shape = b.shape
                got = preconditioned_cg(self._pending, b.reshape(len(b), -1),
                                        np.asarray(start, np.float64).reshape(len(b), -1),
                                        self.factor.solve)
                if got is not None:
                    X, self.iterations = got
                    return X.reshape(shape)
            self.factor.refactor(self._pending)  # no start, or PCG did not converge
            self._pending = None
        return self.factor.solve(b)


class OrderedBlocks:
    """One symmetric matrix in one fill-reducing order, to cut principal sub-blocks from.

    :class:`FixedSolver` with many known sets of one matrix (the transfer's `still`
    sets, a blendshape each) factorises each free block in the order of the first
    factorisation. Cutting a block by sparse fancy indexing (rows, then columns, then
    CSC, then sorting) took 7 ms of the ICT head's 26.7k unknowns; here the matrix is
    permuted once and each block is a mask over its entries: its rows stay sorted, so it
    is the same CSC matrix, bit for bit.

    Parameters
    ----------
    Q : (n, n) sparse matrix
    rank : (n,) int array
        Every unknown's place in the order (:meth:`FixedSolver.ranks`).
    active : (n,) bool array
        The unknowns that take part (:class:`FixedSolver`'s ``active``).
    """

    def __init__(self, Q: sp.spmatrix, rank: np.ndarray, active: np.ndarray) -> None:
        self.Q = sp.csr_matrix(Q, dtype=np.float64)
        self.active = np.asarray(active, bool)
        #: The active unknowns in the order.
        self.order = np.flatnonzero(self.active)
        self.order = self.order[np.argsort(np.asarray(rank)[self.order], kind="stable")]
        P = self.Q[self.order][:, self.order].tocsc()
        P.sort_indices()
        rows, cols = P.indices, entry_columns(P)
        lower = rows >= cols
        self._entries = {False: (P.data, rows, cols),
                         True: (P.data[lower], rows[lower], cols[lower])}

    def block(self, free: np.ndarray, *,
              lower: bool = False) -> tuple[np.ndarray, sp.csc_matrix, np.ndarray]:
        """The unknowns of the ``free`` mask (n,) in the order; their block (CSC), with
        ``lower`` only its lower triangle; and the places among them of those that share
        an entry with an active unknown outside the mask (increasing)."""
        data, rows, cols = self._entries[lower]
        keep_v = free[self.order]
        new = np.cumsum(keep_v) - 1
        keep_r, keep_c = keep_v[rows], keep_v[cols]
        keep = keep_r & keep_c
        m = int(keep_v.sum())
        indptr = np.zeros(m + 1, np.int64)
        np.cumsum(np.bincount(new[cols[keep]], minlength=m), out=indptr[1:])
        B = sp.csc_matrix((data[keep], new[rows[keep]], indptr), shape=(m, m))
        B.has_sorted_indices = True
        touch = np.zeros(len(keep_v), bool)
        touch[cols[keep_c > keep_r]] = True
        touch[rows[keep_r > keep_c]] = True
        return self.order[keep_v], B, new[touch & keep_v]


def preconditioned_cg(
    A: sp.spmatrix,
    B: np.ndarray,
    X0: np.ndarray,
    precondition,
    *,
    rtol: float = PCG_RTOL,
    max_iterations: int = PCG_MAX_ITERATIONS,
) -> tuple[np.ndarray, int] | None:
    """Solve ``A X = B`` by conjugate gradients from ``X0``, each column on its own.

    Parameters
    ----------
    A : (n, n) sparse matrix
        Symmetric positive definite.
    B, X0 : (n, k) float arrays
        Right-hand sides and where to start (e.g. the previous step's solution).
    precondition : callable
        ``precondition(R)`` approximates ``A^-1 R`` for ``R`` (n, k): here the
        solve of a factorisation of a nearby matrix.
    rtol : float
        Converged when every column has ``|B - A X| <= rtol |B|`` (2-norms).
    max_iterations : int
    Returns
    -------
    (X, iterations), or None when it has not converged in ``max_iterations`` (or
    broke down): the caller then solves another way, so a worse solution is never
    returned silently.

    Notes
    -----
    With ``precondition`` the inverse of ``P`` and ``P <= A <= c P`` (the closest-point
    weight raised by ``c``), CG needs about ``sqrt(c) ln(2 / rtol) / 2`` iterations at
    most. Acceptance checks the true residual, not the recurrence's.
    """
    X = np.array(X0, np.float64)
    tolerance = rtol * np.linalg.norm(B, axis=0)
    R = B - A @ X
    if (np.linalg.norm(R, axis=0) <= tolerance).all():
        return X, 0
    Z = precondition(R)
    P = Z.copy()
    rz = np.einsum("ij,ij->j", R, Z)
    for iteration in range(1, max_iterations + 1):
        AP = A @ P
        pap = np.einsum("ij,ij->j", P, AP)
        alpha = np.divide(rz, pap, out=np.zeros_like(rz), where=pap > 0)
        X += alpha * P
        R -= alpha * AP
        if (np.linalg.norm(R, axis=0) <= tolerance).all():
            if (np.linalg.norm(B - A @ X, axis=0) <= tolerance).all():
                return X, iteration
            return None  # the recurrence drifted from the true residual
        Z = precondition(R)
        rz_new = np.einsum("ij,ij->j", R, Z)
        if not np.isfinite(rz_new).all():
            return None
        P = Z + np.divide(rz_new, rz, out=np.zeros_like(rz), where=rz > 0) * P
        rz = rz_new
    return None


def _diagonal_positions(M: sp.csc_matrix) -> np.ndarray:
    """Index into ``M.data`` of the diagonal entries of a square CSC matrix (every
    column must have one: an unknown in no equation makes the system singular)."""
    n = M.shape[0]
    pos = np.flatnonzero(M.indices == entry_columns(M))
    if len(pos) != n:
        raise SolverError("a free unknown takes part in no equation (singular system)")
    return pos

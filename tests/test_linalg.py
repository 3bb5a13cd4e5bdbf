"""The factorisation seam: Factor's backends; FixedSolver (known unknowns eliminated)."""

import numpy as np
import pytest
import scipy.sparse as sp
from helpers import icosphere
from scipy.sparse.linalg import spsolve

from deftransfer import linalg
from deftransfer.errors import ConfigError, SolverError
from deftransfer.geometry import triangle_adjacency
from deftransfer.linalg import (
    BACKENDS,
    Factor,
    FixedSolver,
    backend_available,
    resolve_backend,
)
from deftransfer.sparse_operators import pair_laplacian


def backend_params():
    """Every backend but auto, skipped with the reason where its package is missing."""
    return [
        pytest.param(b, marks=pytest.mark.skipif(
            not backend_available(b), reason=f"{b}: its Python package is not installed"))
        for b in BACKENDS if b != "auto"
    ]


def mesh_matrix(rng, subdivisions=3, shift=0.1):
    """An SPD matrix with a mesh's pattern: the triangle-adjacency Laplacian of an
    icosphere plus a random positive diagonal (like the correspondence matrix)."""
    _, F = icosphere(subdivisions)
    L = pair_laplacian(triangle_adjacency(F), len(F))
    return (L + sp.diags(shift + rng.random(len(F)))).tocsc()


@pytest.mark.parametrize("backend", backend_params())
def test_every_backend_solves_and_refactors_to_1e_9(rng, backend):
    M = mesh_matrix(rng)
    B = rng.standard_normal((M.shape[0], 3))
    factor = Factor(M, backend)
    assert factor.backend == backend
    np.testing.assert_allclose(factor.solve(B), spsolve(M, B), atol=1e-9, rtol=0)
    # Same pattern, other values (what the closest-point iterations do).
    M2 = M + sp.diags(5 * rng.random(M.shape[0]))
    factor.refactor(M2)
    X = factor.solve(B)
    np.testing.assert_allclose(X, spsolve(M2, B), atol=1e-9, rtol=0)
    np.testing.assert_allclose(factor.solve(B[:, 1]), X[:, 1], atol=1e-12, rtol=0)
    assert factor.solve(B[:, :1]).shape == (M.shape[0], 1)


@pytest.mark.parametrize("backend", backend_params())
def test_singular_matrix_is_a_solver_error(rng, backend):
    M = mesh_matrix(rng, subdivisions=1)
    M = sp.block_diag([M, sp.csc_matrix(([0.0], ([0], [0])), shape=(1, 1))], format="csc")
    with pytest.raises(SolverError, match="singular"):
        Factor(M, backend).solve(np.ones(M.shape[0]))


def test_refactor_needs_the_same_pattern(rng):
    M = mesh_matrix(rng, subdivisions=1)
    factor = Factor(M, "splu")
    other = M + sp.csc_matrix(([1.0, 1.0], ([0, 5], [5, 0])), shape=M.shape)
    with pytest.raises(ValueError, match="pattern"):
        factor.refactor(other)
    with pytest.raises(ValueError, match="shape"):
        factor.refactor(M[:-1, :-1])


def test_a_lower_triangle_is_refused_by_a_backend_that_reads_the_whole_matrix(rng):
    M = sp.tril(mesh_matrix(rng, subdivisions=1), format="csc")
    with pytest.raises(ValueError, match="splu backend needs the whole matrix"):
        Factor(M, "splu", ordered=True, lower=True)
    with pytest.raises(ValueError, match="whole matrix"):  # only a block in a given order
        Factor(M, "splu", lower=True)


def test_auto_prefers_cvxopt_cholmod_pardiso_then_metis_for_large_systems(monkeypatch):
    have = set(BACKENDS)
    monkeypatch.setattr(linalg, "backend_available", lambda name: name in have)
    assert resolve_backend("auto", 10) == "cvxopt"
    assert resolve_backend("auto", 10, many_solves=True) == "cholmod"  # block solves
    have.discard("cvxopt")
    assert resolve_backend("auto", 10) == "cholmod"
    have -= {"cholmod", "cholmod-supernodal", "cholmod-simplicial"}
    assert resolve_backend("auto", 10) == "pardiso"
    assert resolve_backend("auto", 10**6, many_solves=True) == "splu-metis"  # slow solves
    have.discard("pardiso")
    assert resolve_backend("auto", linalg.METIS_MIN_SIZE) == "splu-metis"
    assert resolve_backend("auto", linalg.METIS_MIN_SIZE - 1) == "splu"
    # One ordering for many refactorisations pays from fewer unknowns.
    assert resolve_backend("auto", linalg.METIS_REFACTOR_MIN_SIZE, refactors=True) \
        == "splu-metis"
    assert resolve_backend("auto", linalg.METIS_REFACTOR_MIN_SIZE - 1, refactors=True) == "splu"
    have.discard("splu-metis")
    assert resolve_backend("auto", 10**6) == "splu"
    with pytest.raises(ConfigError, match=r"qdldl.*pip install qdldl"):
        have.discard("qdldl")
        resolve_backend("qdldl")
    with pytest.raises(ConfigError, match="expected one of auto, cvxopt, splu"):
        resolve_backend("umfpack")


def test_splu_metis_solves_to_the_same_bits_every_time(rng):
    """METIS seeds its own generator: its ordering, hence every rounding, is the same for
    each factor of one matrix (the results are reproducible)."""
    pytest.importorskip("pymetis", reason="pymetis is not installed")
    M = mesh_matrix(rng)
    B = rng.standard_normal((M.shape[0], 3))
    first = Factor(M, "splu-metis").solve(B)
    np.testing.assert_array_equal(Factor(M, "splu-metis").solve(B), first)


# FixedSolver


def spd(rng, n=40):
    A = sp.random(n, n, density=0.15, random_state=np.random.RandomState(1)) + sp.identity(n)
    return (A.T @ A + 0.1 * sp.identity(n)).tocsr()


def eliminated(Q, b, known, values):
    """The dense reference: minimise x^T Q x / 2 - b^T x with x[known] = values."""
    Q = Q.toarray()
    free = np.setdiff1d(np.arange(len(Q)), known)
    x = np.zeros(b.shape)
    x[known] = values
    x[free] = np.linalg.solve(Q[np.ix_(free, free)], b[free] - Q[np.ix_(free, known)] @ values)
    return x


@pytest.mark.parametrize("backend", backend_params())
def test_equals_the_dense_elimination(rng, backend):
    Q = spd(rng)
    known = np.array([3, 7, 21])
    b, values = rng.normal(size=(40, 3)), rng.normal(size=(3, 3))
    solver = FixedSolver(Q, known[::-1], backend=backend)  # order of `known` is free
    np.testing.assert_array_equal(solver.known, known)
    np.testing.assert_allclose(solver.solve(b, values), eliminated(Q, b, known, values),
                               atol=1e-10)


@pytest.mark.parametrize("backend", backend_params())
def test_a_known_set_in_another_solvers_order_equals_the_dense_elimination(rng, backend):
    """Still sets of blendshapes: factorised in the first solver's order, no analysis."""
    Q = mesh_matrix(rng, 2)
    first = FixedSolver(Q, [0], backend=backend, many_solves=True)
    rank = first.ranks()
    ordered = backend in linalg.ORDERED_BACKENDS
    assert (rank is not None) == ordered
    known = np.unique(rng.integers(0, Q.shape[0], 60))
    b, values = rng.normal(size=(Q.shape[0], 3)), rng.normal(size=(len(known), 3))
    solver = FixedSolver(Q, known, backend=backend, many_solves=True, rank=rank)
    np.testing.assert_allclose(solver.solve(b, values), eliminated(Q, b, known, values),
                               atol=1e-10)
    if ordered:  # the free unknowns are taken in the first solver's order
        assert (np.diff(rank[solver.free]) > 0).all()


@pytest.mark.parametrize("backend", [b for b in linalg.ORDERED_BACKENDS
                                     if backend_available(b)])
def test_a_block_cut_by_masks_equals_the_indexed_one_bit_for_bit(rng, backend, monkeypatch):
    """OrderedBlocks (many still sets of one matrix) gives the solver that rank gives."""
    Q = mesh_matrix(rng, 2)
    active = np.ones(Q.shape[0], bool)
    active[[5, 17]] = False
    Q = sp.diags(active.astype(float)) @ Q @ sp.diags(active.astype(float))
    first = FixedSolver(Q, [0], backend=backend, many_solves=True, active=active)
    blocks = linalg.OrderedBlocks(Q, first.ranks(), active)
    b = rng.normal(size=(Q.shape[0], 3))
    for _ in range(3):
        known = np.unique(rng.integers(0, Q.shape[0], 60))
        values = rng.normal(size=(len(np.setdiff1d(known, [5, 17])), 3))
        cut = FixedSolver(Q, known, backend=backend, many_solves=True, blocks=blocks)
        indexed = FixedSolver(Q, known, backend=backend, many_solves=True, active=active,
                              rank=first.ranks())
        np.testing.assert_array_equal(cut.free, indexed.free)
        X = cut.solve(b, values)
        np.testing.assert_array_equal(X, indexed.solve(b, values))
    # A lazy refactor runs PCG on the whole block, which a lower-triangle cut does not
    # hold: it factorises at once instead.
    runs = []
    monkeypatch.setattr(linalg, "preconditioned_cg", lambda *args: runs.append(args))
    cut.refactor(lazily=True)
    np.testing.assert_array_equal(cut.solve(b, values, start=X), X)
    assert len(runs) == (backend not in linalg.LOWER_BACKENDS)


def test_a_block_cut_as_its_lower_triangle_with_the_free_unknowns_that_touch_known_ones(rng):
    """OrderedBlocks.block: the lower triangle of the whole cut, bit for bit, and the places
    of the free unknowns that share an entry with a known active one, inactive ones aside."""
    Q = mesh_matrix(rng, 2)
    n = Q.shape[0]
    active = np.ones(n, bool)
    active[[5, 17]] = False
    blocks = linalg.OrderedBlocks(Q, rng.permutation(n), active)
    free = active.copy()
    free[rng.choice(np.flatnonzero(active), 60, replace=False)] = False
    order, whole, touch = blocks.block(free)
    _, lower, touch_lower = blocks.block(free, lower=True)
    assert (sp.tril(whole, format="csc") != lower).nnz == 0
    np.testing.assert_array_equal(lower.data, sp.tril(whole, format="csc").data)
    np.testing.assert_array_equal(touch, touch_lower)
    known_active = active & ~free
    near = (abs(Q) @ known_active.astype(float)) > 0
    np.testing.assert_array_equal(touch, np.flatnonzero(near[order]))


def test_refactor_with_a_diagonal_equals_a_fresh_solver(rng):
    Q = spd(rng)
    known = np.array([0, 5])
    b, values = rng.normal(size=(40, 2)), rng.normal(size=(2, 2))
    d = rng.uniform(0, 10, 40)
    solver = FixedSolver(Q, known)
    solver.refactor(d)
    fresh = FixedSolver(Q + sp.diags(d), known)
    np.testing.assert_allclose(solver.solve(b, values), fresh.solve(b, values), atol=1e-12)
    solver.refactor()  # back to Q alone
    np.testing.assert_allclose(solver.solve(b, values), eliminated(Q, b, known, values),
                               atol=1e-10)


def test_inactive_unknowns_are_neither_solved_nor_fixed(rng):
    Q = spd(rng).tolil()
    Q[10, :] = 0
    Q[:, 10] = 0  # unknown 10 takes part in no equation
    active = np.ones(40, bool)
    active[10] = False
    b = rng.normal(size=40)
    solver = FixedSolver(Q.tocsr(), [10, 2], active=active)
    np.testing.assert_array_equal(solver.known, [2])
    x = solver.solve(b, np.array([1.5]))
    assert x[10] == 0 and x[2] == 1.5
    keep = np.flatnonzero(active)
    sub = sp.csr_matrix(Q.tocsr()[keep][:, keep])
    np.testing.assert_allclose(x[keep], eliminated(sub, b[keep], [2], np.array([1.5])),
                               atol=1e-10)
    with pytest.raises(SolverError, match="takes part in no equation"):
        FixedSolver(Q.tocsr(), [2])  # active by default: singular


def test_values_must_fit_the_known_set(rng):
    solver = FixedSolver(spd(rng), [1, 2])
    with pytest.raises(ValueError, match="2 known unknowns need values of shape"):
        solver.solve(np.zeros((40, 3)), np.zeros((3, 3)))


# Warm-started PCG (FixedSolver.refactor(lazily=True))


def test_a_lazy_refactor_solves_by_pcg_to_a_fresh_factorisation(rng):
    Q, known = mesh_matrix(rng), np.array([0, 9])
    n = Q.shape[0]
    b, values = rng.normal(size=(n, 3)), rng.normal(size=(2, 3))
    d = rng.uniform(0, 1, n)
    solver = FixedSolver(Q, known, backend="splu", diagonal=d)
    previous = solver.solve(b, values)
    solver.refactor(3 * d, lazily=True)  # the weight raised 3x: condition number <= 3
    X = solver.solve(b, values, start=previous)
    assert 0 < solver.iterations < 20
    fresh = FixedSolver(Q, known, backend="splu", diagonal=3 * d).solve(b, values)
    np.testing.assert_allclose(X, fresh, atol=1e-9 * np.abs(fresh).max(), rtol=0)
    free = solver.free
    M = (Q + sp.diags(3 * d)).tocsr()[free]
    residual = b[free] - M[:, free] @ X[free] - M[:, known] @ values
    assert (np.linalg.norm(residual, axis=0)
            <= linalg.PCG_RTOL * np.linalg.norm(b[free] - M[:, known] @ values, axis=0)).all()


def test_pcg_that_does_not_converge_factorises_the_matrix_after_all(rng, monkeypatch):
    Q, known = mesh_matrix(rng), np.array([4])
    b, values = rng.normal(size=(Q.shape[0], 2)), rng.normal(size=(1, 2))
    d = rng.uniform(0, 1, Q.shape[0])
    solver = FixedSolver(Q, known, backend="splu", diagonal=d)
    previous = solver.solve(b, values)
    fresh = FixedSolver(Q, known, backend="splu", diagonal=100 * d).solve(b, values)
    monkeypatch.setattr(linalg, "preconditioned_cg", lambda *args, **kwargs: None)
    solver.refactor(100 * d, lazily=True)
    np.testing.assert_allclose(solver.solve(b, values, start=previous), fresh, atol=1e-12)
    assert solver.iterations is None
    monkeypatch.undo()
    # factorised now: the next solve back-substitutes the new matrix, no PCG
    np.testing.assert_allclose(solver.solve(b, values, start=previous), fresh, atol=1e-12)
    assert solver.iterations is None


def test_pcg_returns_nothing_unless_the_true_residual_meets_the_tolerance(rng):
    P = mesh_matrix(rng)  # a Laplacian plus a diagonal of at least 0.1
    B = rng.normal(size=(P.shape[0], 2))
    A = P + sp.diags(rng.uniform(0, 0.1, P.shape[0]))  # P <= A <= 2P
    P = Factor(P, "splu")
    assert linalg.preconditioned_cg(A, B, np.zeros_like(B), P.solve, max_iterations=2) is None
    X, iterations = linalg.preconditioned_cg(A, B, np.zeros_like(B), P.solve)
    assert 2 < iterations <= linalg.PCG_MAX_ITERATIONS
    assert (np.linalg.norm(B - A @ X, axis=0) <= 1e-10 * np.linalg.norm(B, axis=0)).all()
    assert linalg.preconditioned_cg(A, B, X, P.solve)[1] == 0  # started at the solution

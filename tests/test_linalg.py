"""The factorisation seam: FixedSolver (eliminated known unknowns) over Factor."""

import numpy as np
import pytest
import scipy.sparse as sp

from deftransfer.errors import SolverError
from deftransfer.linalg import FixedSolver, cholmod_available

BACKENDS = ["splu", pytest.param("cholmod", marks=pytest.mark.skipif(
    not cholmod_available(), reason="scikit-sparse not installed"))]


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


@pytest.mark.parametrize("backend", BACKENDS)
def test_equals_the_dense_elimination(rng, backend):
    Q = spd(rng)
    known = np.array([3, 7, 21])
    b, values = rng.normal(size=(40, 3)), rng.normal(size=(3, 3))
    solver = FixedSolver(Q, known[::-1], backend=backend)  # order of `known` is free
    np.testing.assert_array_equal(solver.known, known)
    np.testing.assert_allclose(solver.solve(b, values), eliminated(Q, b, known, values),
                               atol=1e-10)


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

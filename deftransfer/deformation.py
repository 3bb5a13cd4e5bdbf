"""The correspondence's deformation of the source into the target's shape (paper Sec. 5):
the energy ``w_S E_S + w_I E_I`` and the progressive closest-point iterations, each a
factorisation of one pattern (or warm-started PCG on the last one)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import scipy.sparse as sp

from .closest_points import ClosestPointSurface, closest_point_surface, closest_valid_points
from .geometry import frame_inverses, surface_size, triangle_adjacency, vertex_normals
from .linalg import FixedSolver, resolve_backend
from .settings import (
    PIECE_HOLD,
    WARM_START_BACKENDS,
    WARM_START_MIN_SIZE,
    WARM_START_MIN_WEIGHT,
    WARM_START_RATIO,
    Settings,
)
from .sparse_operators import expand3, frame_operator, pair_laplacian, stacked_transposes

#: Progress callback: ``(done, total, message)``.
Progress = Callable[[int, int, str], None]


def correspondence_energy(
    V: np.ndarray, F: np.ndarray, settings: Settings
) -> tuple[sp.csr_matrix, np.ndarray]:
    """``w_S E_S + w_I E_I`` as ``x^T Q x - 2 x^T b + const`` over vertices and fourth vertices.

    Parameters
    ----------
    V : (n, 3) float array
        The (aligned) source reference.
    F : (m, 3) int array
        Its non-degenerate triangles.

    Returns
    -------
    Q : (n + m, n + m) sparse matrix
    b : (n + m, 3) float array

    Notes
    -----
    Paper Eq. 11 (E_S over edge-adjacent triangles) and Eq. 12 (E_I); unknown
    ``n + i`` is triangle ``i``'s fourth vertex.
    """
    n, m = len(V), len(F)
    G = frame_operator(F, frame_inverses(V, F), n)
    smooth = pair_laplacian(triangle_adjacency(F), m)
    inner = settings.w_smooth * expand3(smooth) + settings.w_identity * sp.identity(3 * m)
    Q = (G.T @ inner @ G).tocsr()
    identities = stacked_transposes(np.broadcast_to(np.eye(3), (m, 3, 3)))
    return Q, settings.w_identity * (G.T @ identities)


def deformed_source(
    *,
    V_source: np.ndarray,
    F_source: np.ndarray,
    V_target: np.ndarray,
    F_target: np.ndarray,
    markers: np.ndarray,
    settings: Settings,
    progress: Progress | None = None,
    warm_start: bool | None = None,
    groups: tuple[np.ndarray, np.ndarray] | None = None,
    schedule: tuple[float, ...] | None = None,
    size: float | None = None,
) -> tuple[np.ndarray, list[dict], dict]:
    """The source deformed into the target's shape: progressive closest points (paper Sec. 5).

    Parameters
    ----------
    V_source : (n, 3) float array
        The source reference, already in the target's frame (see :func:`correspond`).
    F_source, F_target : int arrays
        Non-degenerate triangles only.
    markers : (k, 2) int array
    warm_start : bool, optional
        Solve a step by PCG preconditioned with the last factorisation and started
        from the previous step's solution, when its weight is at most
        :data:`~deftransfer.settings.WARM_START_RATIO` times the factorised one's, and
        that is at least :data:`~deftransfer.settings.WARM_START_MIN_WEIGHT`.
        Default: where the backend is one of
        :data:`~deftransfer.settings.WARM_START_BACKENDS` and the system has at least
        :data:`~deftransfer.settings.WARM_START_MIN_SIZE` unknowns.
    groups : ((n,), (len(F_target),)) int arrays, optional
        Where closest points may lie: each source vertex's group and each target
        triangle's (:func:`paired_groups`); a vertex looks only on its group's
        triangles, one of group -1 is not pulled. Default: everywhere.
    schedule : tuple of float, optional
        The closest-point weights, default ``settings.w_closest``. Without markers
        (pieces fitted alone) it must start above 0, and a weak pull
        (:data:`~deftransfer.settings.PIECE_HOLD`) to the start keeps a piece that
        finds no closest point where it is.
    size : float, optional
        The length E_C's weights are in units of; default: the target's size
        (:func:`~deftransfer.geometry.surface_size`).

    Returns
    -------
    V_deformed : (n, 3) float array
    history : list of dict
        Per closest-point iteration: its weight, the fraction of vertices with a
        valid closest point and their mean distance (in units of the target's size).
    timings : dict
        ``factorisations`` (with their solves), ``slowest_factorisation`` and ``setup``
        seconds; the ``backend`` used and ``pcg_iterations`` (per step, the PCG
        iterations; None where the step was factorised).

    Notes
    -----
    Between iterations only the diagonal changes (the closest-point weights), so
    the pattern is fixed and a backend that can reuses its symbolic analysis. A
    step solved by PCG meets the relative residual
    :data:`~deftransfer.settings.PCG_RTOL`, or is factorised after all
    (:func:`deftransfer.linalg.preconditioned_cg`).
    """
    t0 = time.perf_counter()
    n = len(V_source)
    Q, b = correspondence_energy(V_source, F_source, settings)
    active, moving, values, X = _deformation_unknowns(V_source, F_source, V_target, markers)
    size = surface_size(V_target, F_target) if size is None else size
    scale = 1.0 / size**2  # E_C in units of the target's size
    if groups is None:
        surface = closest_point_surface(V_target, F_target)
        pulled, pulled_groups = moving, None
    else:
        surface = closest_point_surface(V_target, F_target, groups[1])
        pulled = moving[groups[0][moving] >= 0]
        pulled_groups = groups[0][pulled]
    hold = None
    if not len(markers):  # nothing pins a piece that finds no closest point
        hold = np.zeros(len(X))
        hold[moving] = PIECE_HOLD * scale
    solver: FixedSolver | None = None
    history, iterations = [], []
    solve_time = slowest = 0.0
    w_factored = 0.0  # the weight of the last factorised matrix
    t_loop = time.perf_counter()
    schedule = settings.w_closest if schedule is None else schedule
    start = X.copy()
    for it, w_c in enumerate(schedule):
        diagonal, rhs = None, b
        if w_c > 0:
            diagonal, rhs, record = _closest_point_term(
                X[:n], F_source, b, pulled, surface, groups=pulled_groups, scale=scale,
                w_closest=w_c, settings=settings)
            history.append(record)
        if hold is not None:
            diagonal = hold if diagonal is None else diagonal + hold
            rhs = rhs + hold[:, None] * start
        t_solve = time.perf_counter()
        lazily = (solver is not None and WARM_START_MIN_WEIGHT <= w_factored
                  and w_c <= WARM_START_RATIO * w_factored
                  and (_warm_start_pays(solver) if warm_start is None else warm_start))
        solver = _refactored(solver, Q, markers[:, 0], active=active, diagonal=diagonal,
                             backend=settings.solver, lazily=lazily)
        slowest = max(slowest, time.perf_counter() - t_solve)
        solved = solver.solve(rhs, values[solver.known], start=X if lazily else None)
        iterations.append(solver.iterations)
        if solver.iterations is None:
            w_factored = w_c
        X[solver.free] = solved[solver.free]
        X[solver.known] = solved[solver.known]
        solve_time += time.perf_counter() - t_solve
        if progress is not None:
            progress(it + 1, len(schedule), f"closest-point iteration {it + 1}/{len(schedule)}")
    timings = {"factorisations": solve_time, "slowest_factorisation": slowest,
               "setup": t_loop - t0, "backend": solver.backend if solver else settings.solver,
               "pcg_iterations": iterations}
    return X[:n].copy(), history, timings


def _deformation_unknowns(
    V_source: np.ndarray, F_source: np.ndarray, V_target: np.ndarray, markers: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The unknowns of the deformation: the vertices and fourth vertices.

    Returns
    -------
    active : (n + m,) bool array
        The unknowns solved for: every vertex of a triangle, every fourth vertex.
    moving : int array
        The active vertices that are no markers: those E_C pulls.
    values : (n + m, 3) float array
        The markers' known positions (their target vertices).
    X : (n + m, 3) float array
        Where the iterations start: the source, fourth vertices at 0.
    """
    n, m = len(V_source), len(F_source)
    active = np.ones(n + m, bool)
    active[:n] = False
    active[F_source.ravel()] = True
    is_marker = np.zeros(n, bool)
    is_marker[markers[:, 0]] = True
    moving = np.flatnonzero(active[:n] & ~is_marker)  # the vertices E_C pulls
    values = np.zeros((n + m, 3))
    values[markers[:, 0]] = V_target[markers[:, 1]]
    X = np.zeros((n + m, 3))
    X[:n] = V_source
    return active, moving, values, X


def _warm_start_pays(solver: FixedSolver) -> bool:
    """Whether warm-started PCG is worth it for this system by default (its backend and
    size; see :data:`~deftransfer.settings.WARM_START_BACKENDS`)."""
    return solver.backend in WARM_START_BACKENDS and len(solver.free) >= WARM_START_MIN_SIZE


def _refactored(
    solver: FixedSolver | None, Q: sp.spmatrix, known: np.ndarray, *, active: np.ndarray,
    diagonal: np.ndarray | None, backend: str, lazily: bool = False,
) -> FixedSolver:
    """The system factorised with E_C's ``diagonal``: ``solver`` refactorised (the pattern
    is the same; ``lazily``: see :meth:`FixedSolver.refactor`), or the first factorisation
    when there is none yet."""
    if solver is None:  # in the backend for a matrix refactorised on one pattern
        backend = resolve_backend(backend, int(active.sum()), refactors=True)
        return FixedSolver(Q, known, active=active, diagonal=diagonal, backend=backend)
    solver.refactor(diagonal, lazily=lazily)
    return solver


def _closest_point_term(
    V: np.ndarray, F: np.ndarray, b: np.ndarray, moving: np.ndarray,
    surface: ClosestPointSurface, *, groups: np.ndarray | None, scale: float,
    w_closest: float, settings: Settings,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """E_C at weight ``w_closest`` for the deformed source ``V``: each moving vertex pulled
    to its closest valid point on the target (paper Eq. 13), in its group (``groups``,
    per moving vertex) where there are groups.

    Parameters
    ----------
    scale : float
        ``1 / size**2`` of the target (E_C in units of its size).

    Returns
    -------
    diagonal : (n + m,) float array
        The weights E_C adds to the system's diagonal (0 where no valid point was found).
    rhs : (n + m, 3) float array
        ``b`` plus the weighted closest points.
    record : dict
        The iteration's weight, the fraction of vertices with a valid closest point and
        their mean distance, in units of the target's size.
    """
    C, ok = closest_valid_points(
        V[moving],
        vertex_normals(V, F)[moving],
        surface,
        mode=settings.closest_point,
        neighbours=settings.closest_point_neighbours,
        min_cos=float(np.cos(np.radians(settings.max_normal_angle))),
        groups=groups,
    )
    weight = w_closest * scale * ok
    diagonal = np.zeros(len(b))
    diagonal[moving] = weight
    rhs = b.copy()
    rhs[moving] += weight[:, None] * C
    dist = np.linalg.norm(C - V[moving], axis=1)[ok]
    record = {
        "w_closest": w_closest,
        "valid_fraction": float(ok.mean()) if len(ok) else 1.0,
        "mean_distance": float(dist.mean()) * np.sqrt(scale) if len(dist) else 0.0,
    }
    return diagonal, rhs, record

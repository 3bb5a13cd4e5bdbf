"""The one shared checker for arrays entering the library (meshes, markers, poses)."""

from __future__ import annotations

import numpy as np

from .errors import ConfigError, MarkerError, MeshError, PoseError
from .settings import Constraints


def checked_mesh(V: np.ndarray, F: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``V`` as (n, 3) float64 and ``F`` as (m, 3) int64, or a :class:`MeshError`.

    Parameters
    ----------
    name : str
        What the mesh is ("source", "target", or a file name), for messages.
    """
    V = np.asarray(V)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0:
        raise MeshError(f"{name}: vertices must be an (n, 3) array, got shape {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise MeshError(f"{name}: faces must be an (m, 3) array of triangles, got shape {F.shape}")
    if not np.issubdtype(F.dtype, np.integer):
        if not np.issubdtype(F.dtype, np.floating) or not np.all(F == np.round(F)):
            raise MeshError(f"{name}: face indices must be whole numbers")
    V = V.astype(np.float64, copy=False)
    F = F.astype(np.int64, copy=False)
    if not np.isfinite(V).all():
        i = int(np.flatnonzero(~np.isfinite(V).all(axis=1))[0])
        raise MeshError(f"{name}: vertex {i} has a non-finite coordinate {V[i].tolist()}")
    if F.min() < 0 or F.max() >= len(V):
        bad = int(F[(F < 0) | (F >= len(V))][0])
        raise MeshError(
            f"{name}: face index {bad} is out of range (the mesh has {len(V)} vertices, "
            "indices are 0-based)"
        )
    return V, F


def checked_markers(
    markers: np.ndarray, *, n_source: int, n_target: int, where: str = "markers"
) -> np.ndarray:
    """Markers as a (k, 2) int64 array whose indices fit both meshes, or a :class:`MarkerError`."""
    M = np.asarray(markers)
    if M.size == 0:
        raise MarkerError(f"{where}: no markers; give at least one source:target vertex pair")
    if M.ndim != 2 or M.shape[1] != 2:
        raise MarkerError(f"{where}: expected (k, 2) source/target index pairs, got {M.shape}")
    if not np.issubdtype(M.dtype, np.integer):
        if not np.issubdtype(M.dtype, np.floating) or not np.all(M == np.round(M)):
            raise MarkerError(f"{where}: vertex indices must be whole numbers")
    M = M.astype(np.int64)
    for col, side, n in ((0, "source", n_source), (1, "target", n_target)):
        bad = (M[:, col] < 0) | (M[:, col] >= n)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise MarkerError(
                f"{where}[{k}]: {side} vertex {int(M[k, col])} is out of range (the {side} "
                f"mesh has {n} vertices; indices are 0-based)"
            )
    return unique_markers(M, where)


def unique_markers(M: np.ndarray, where: str) -> np.ndarray:
    """Markers with exact repeats dropped (first kept, order kept), or a :class:`MarkerError`
    when one source vertex is given two different targets."""
    M = np.asarray(M, np.int64).reshape(-1, 2)
    _, first = np.unique(M, axis=0, return_index=True)
    M = M[np.sort(first)]
    src, count = np.unique(M[:, 0], return_counts=True)
    if (count > 1).any():
        s = int(src[count > 1][0])
        targets = M[M[:, 0] == s, 1].tolist()
        raise MarkerError(
            f"{where}: source vertex {s} is given {len(targets)} different targets {targets}; "
            "keep one"
        )
    return M


def checked_pose(V_pose: np.ndarray, n: int, name: str) -> np.ndarray:
    """A pose as an (n, 3) float64 array, or a :class:`PoseError`."""
    P = np.asarray(V_pose, dtype=np.float64)
    if P.ndim != 2 or P.shape != (n, 3):
        raise PoseError(
            f"{name}: has {P.shape[0] if P.ndim == 2 else '?'} vertices, the source reference "
            f"has {n}; a pose must be the reference mesh re-posed"
        )
    if not np.isfinite(P).all():
        i = int(np.flatnonzero(~np.isfinite(P).all(axis=1))[0])
        raise PoseError(f"{name}: vertex {i} has a non-finite coordinate {P[i].tolist()}")
    return P


def checked_poses(poses: np.ndarray, n: int, name: str = "pose") -> np.ndarray:
    """Poses as a (P, n, 3) float64 array, or a :class:`PoseError` naming the first bad
    one (``pose 2: ...``), as :func:`checked_pose` would; one pass over the array.

    Raises
    ------
    ValueError
        ``poses`` is not 3-dimensional (a wiring mistake, not the user's).
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3:
        raise ValueError(f"poses must have shape (P, n, 3), got {poses.shape}")
    if len(poses) and poses.shape[1:] != (n, 3):
        checked_pose(poses[0], n, f"{name} 0")
    # Over each pose's values at once (a reduction over the last axis of three is 20x
    # slower on a pose of the ICT head).
    bad = np.flatnonzero(~np.isfinite(poses.reshape(len(poses), -1)).all(axis=1))
    if len(bad):
        checked_pose(poses[bad[0]], n, f"{name} {bad[0]}")
    return poses


def checked_constraints(
    constraints: Constraints, *, n_source: int, n_target: int, where: str = "constraints"
) -> Constraints:
    """Constraints whose indices fit both meshes and do not contradict each other, or a
    :class:`ConfigError`."""
    follow, fixed = constraints.follow, constraints.fixed
    for name, idx, side, n in (("follow", follow[:, 0], "source", n_source),
                               ("follow", follow[:, 1], "target", n_target),
                               ("fixed", fixed, "target", n_target)):
        bad = (idx < 0) | (idx >= n)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise ConfigError(
                f"{where} {name}[{k}]: {side} vertex {int(idx[k])} is out of range (the {side} "
                f"mesh has {n} vertices; indices are 0-based)"
            )
    targets, count = np.unique(np.r_[np.unique(follow, axis=0)[:, 1], np.unique(fixed)],
                               return_counts=True)
    if (count > 1).any():
        t = int(targets[count > 1][0])
        raise ConfigError(
            f"{where}: target vertex {t} is constrained twice (in follow and fixed, or following "
            "two source vertices); keep one"
        )
    return constraints


def checked_vertices(V: np.ndarray, name: str, dtype: type = np.float64) -> np.ndarray:
    """Positions as an (n, 3) array of ``dtype`` (n >= 1, all finite), or a :class:`MeshError`.

    The finiteness check comes after the cast, so a value beyond ``dtype``'s range
    (a float32 page's) is reported too.

    Examples
    --------
    >>> checked_vertices([[0, 0, 0]], "V", np.float32).dtype
    dtype('float32')
    """
    V = np.asarray(V)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0:
        raise MeshError(f"{name}: expected an (n, 3) array of positions, got shape {V.shape}")
    with np.errstate(over="ignore", invalid="ignore"):  # reported below instead
        V = V.astype(dtype)
    if not np.isfinite(V).all():
        raise MeshError(f"{name}: positions must be finite (found NaN or inf)")
    return V


def checked_faces(F: np.ndarray, n: int, name: str) -> np.ndarray:
    """Triangles as an (m, 3) int64 array (m >= 1) indexing ``n`` vertices, or a
    :class:`MeshError`.

    Unlike :func:`checked_mesh`, whole-number floats are not accepted: these are
    arrays the library made, so a float here is a wiring mistake.
    """
    F = np.asarray(F)
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0 or F.dtype.kind not in "iu":
        raise MeshError(
            f"{name}: expected an (m, 3) integer array of triangles, got {F.dtype} {F.shape}"
        )
    if F.min() < 0 or F.max() >= n:
        raise MeshError(
            f"{name}: vertex index {int(F.max()) if F.max() >= n else int(F.min())} "
            f"is out of range (the mesh has {n} vertices; indices are 0-based)"
        )
    return F.astype(np.int64)


def checked_index_pairs(A: np.ndarray | None, bounds: tuple[int, int], name: str,
                        error: type[Exception], what: tuple[str, str]) -> np.ndarray:
    """Index pairs as a (k, 2) int64 array (k may be 0; None is no pairs) whose columns
    are below ``bounds``, or ``error``.

    Parameters
    ----------
    bounds : (int, int)
        The exclusive upper bound of each column.
    name : str
        The array's name in messages (``markers``, ``pairs``).
    error : exception class
        What to raise (:class:`MarkerError`, :class:`CorrespondenceError`, ...).
    what : (str, str)
        What each column holds, for messages (``("source vertex", "target vertex")``).

    Examples
    --------
    >>> checked_index_pairs(None, (3, 3), "markers", MarkerError, ("a", "b")).shape
    (0, 2)
    """
    A = np.asarray([] if A is None else A)
    if A.size == 0:
        return np.zeros((0, 2), np.int64)
    if A.ndim != 2 or A.shape[1] != 2 or A.dtype.kind not in "iu":
        raise error(f"{name}: expected a (k, 2) integer array, got {A.dtype} {A.shape}")
    A = A.astype(np.int64)
    for col in (0, 1):
        bad = np.flatnonzero((A[:, col] < 0) | (A[:, col] >= bounds[col]))
        if len(bad):
            r = int(bad[0])
            raise error(
                f"{name}[{r}]: {what[col]} {int(A[r, col])} is out of range "
                f"({what[col]} indices are 0-based, below {bounds[col]})"
            )
    return A


def checked_rotation(R: np.ndarray | None, name: str) -> np.ndarray | None:
    """A proper rotation as a (3, 3) float64 array (None stays None), or a :class:`MeshError`.

    Examples
    --------
    >>> checked_rotation(np.eye(3), "frame").shape
    (3, 3)
    """
    if R is None:
        return None
    R = np.asarray(R, np.float64)
    if R.shape != (3, 3) or not np.isfinite(R).all() or not np.allclose(
            R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
        raise MeshError(f"{name}: expected a 3 x 3 rotation matrix, got shape {R.shape}")
    return R

"""Closest valid points on a target surface (paper Sec. 5's E_C): a KD-tree of the
target's triangle centroids, candidates tested with their normals and the exact
point-triangle distance, seeded by the nearest centroid (the slides' appendix)."""

from __future__ import annotations

import dataclasses

import numpy as np

from .geometry import closest_points_on_triangles, face_normals, triangle_centroids, vertex_normals
from .settings import Settings


def query_workers(n_queries: int) -> int:
    """KD-tree query threads: both cores for large batches; one for small ones, where
    starting threads costs more than it saves."""
    return -1 if n_queries >= 2000 else 1


#: The closest-point search looks no further than this many triangles for a point.
_MAX_CANDIDATES = 1024

#: KD-tree options: sliding-midpoint splits without node compaction build and
#: query faster on mesh points than the defaults (24 vs 35 ms for the horse's
#: vertices against the camel's triangles); results are the same.
TREE_OPTIONS = {"balanced_tree": False, "compact_nodes": False}


@dataclasses.dataclass(frozen=True)
class ClosestPointSurface:
    """The target's valid triangles with what the closest-point search needs."""

    V: np.ndarray
    F: np.ndarray
    normals: np.ndarray
    vertex_normals: np.ndarray
    tree: object  # cKDTree of the vertices
    centroid_tree: object  # cKDTree of the triangle centroids
    radii: np.ndarray  # distance from each centroid to its farthest corner
    #: Per triangle (and vertex) the group a query point must belong to, to find its
    #: closest point there (pieces paired with pieces); None: any point anywhere.
    groups: np.ndarray | None = None
    vertex_groups: np.ndarray | None = None


def closest_point_surface(
    V: np.ndarray, F: np.ndarray, groups: np.ndarray | None = None
) -> ClosestPointSurface:
    """The target (its valid triangles ``F``) made ready for :func:`closest_valid_points`;
    ``groups`` (m,) int: each triangle's group (see :func:`closest_valid_points`)."""
    from scipy.spatial import cKDTree  # here: the transfer step never needs it (0.1 s import)

    centroids = triangle_centroids(V, F)
    vertex_groups = None
    if groups is not None:
        groups = np.asarray(groups, np.int64)
        vertex_groups = np.full(len(V), -2, np.int64)  # -2: in no triangle, no group
        vertex_groups[F.ravel()] = np.repeat(groups, 3)
    return ClosestPointSurface(
        V=V,
        F=F,
        normals=face_normals(V, F),
        vertex_normals=vertex_normals(V, F),
        tree=cKDTree(V, **TREE_OPTIONS),
        centroid_tree=cKDTree(centroids, **TREE_OPTIONS),
        radii=np.linalg.norm(V[F] - centroids[:, None, :], axis=2).max(axis=1),
        groups=groups,
        vertex_groups=vertex_groups,
    )


def closest_valid_points(
    P: np.ndarray,
    N: np.ndarray,
    surface: ClosestPointSurface,
    *,
    mode: str = "surface",
    neighbours: int = Settings.closest_point_neighbours,
    min_cos: float = 0.0,
    groups: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Closest points on the target with a compatible normal, for points ``P``.

    Parameters
    ----------
    P, N : (k, 3) float arrays
        Query points and their unit normals.
    mode : {"surface", "vertex"}
        "surface": candidates are the ``neighbours`` target triangles with the
        nearest centroids (KD-tree); each is tested with its normal and the closest
        point on it is computed exactly (the slides' appendix, seeded by centroids
        rather than vertices: as exact on the paper's meshes at a third of the
        cost). "vertex": the nearest compatible target vertex (the original).
    min_cos : float
        A candidate is valid if ``dot(normal, N) > min_cos``.
    groups : (k,) int array, optional
        Each point's group: a candidate is valid only in the same group (the
        surface's ``groups``), so a tooth's points find their closest points on its
        counterpart only. Needs a surface made with groups.

    Returns
    -------
    C : (k, 3) float array
        The closest valid points (the query point itself where there is none).
    ok : (k,) bool array
        Where a valid point was found.
    """
    if mode == "vertex":
        k = min(neighbours, len(surface.V))
        _, nearest = surface.tree.query(P, k=k, workers=query_workers(len(P)))
        nearest = nearest.reshape(len(P), k)
        cos = np.einsum("ikj,ij->ik", surface.vertex_normals[nearest], N)
        good = cos > min_cos
        if groups is not None:
            good &= surface.vertex_groups[nearest] == groups[:, None]
        first = np.argmax(good, axis=1)
        ok = good[np.arange(len(P)), first]
        C = np.where(ok[:, None], surface.V[nearest[np.arange(len(P)), first]], P)
        return C, ok
    # Candidates: the k triangles with the nearest centroids. The closest point on
    # the first valid one bounds the distance; a candidate whose centroid distance
    # minus its radius is beyond that bound cannot be closer and is skipped, so the
    # result is exact over the k candidates at a fraction of the tests.
    k = min(neighbours, len(surface.F))
    dist, faces = surface.centroid_tree.query(P, k=k, workers=query_workers(len(P)))
    dist, faces = dist.reshape(len(P), k), faces.reshape(len(P), k)
    good = np.einsum("ikj,ij->ik", surface.normals[faces], N) > min_cos
    if groups is not None:
        good &= surface.groups[faces] == groups[:, None]
    rows = np.arange(len(P))
    first = np.argmax(good, axis=1)
    ok = good[rows, first]
    seed = rows[ok]
    Q0 = _closest_on(surface, P[seed], faces[seed, first[seed]])
    bound = np.full(len(P), -np.inf)
    bound[seed] = np.linalg.norm(Q0 - P[seed], axis=1)
    maybe = good & (dist - surface.radii[faces] < bound[:, None])
    maybe[rows, first] = False
    pi, pj = np.nonzero(maybe)
    Q1 = _closest_on(surface, P[pi], faces[pi, pj])
    owner = np.r_[seed, pi]
    Q = np.vstack([Q0, Q1])
    d = np.r_[bound[seed], np.linalg.norm(Q1 - P[pi], axis=1)]
    order = np.lexsort((d, owner))
    owner, Q = owner[order], Q[order]
    win = np.r_[True, owner[1:] != owner[:-1]] if len(owner) else np.zeros(0, bool)
    C = P.copy()
    C[owner[win]] = Q[win]
    # No valid candidate (e.g. near a thin part whose nearest side faces away): look
    # further, four times as many candidates at a time.
    lost = np.flatnonzero(~ok)
    if len(lost) and k < min(len(surface.F), _MAX_CANDIDATES):
        C[lost], ok[lost] = closest_valid_points(
            P[lost], N[lost], surface, mode=mode, neighbours=4 * k, min_cos=min_cos,
            groups=None if groups is None else groups[lost],
        )
    return C, ok


def _closest_on(surface: ClosestPointSurface, P: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = surface.F[faces]
    return closest_points_on_triangles(
        P, surface.V[tri[:, 0]], surface.V[tri[:, 1]], surface.V[tri[:, 2]]
    )

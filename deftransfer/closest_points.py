"""Closest valid points on a target surface (paper Sec. 5's E_C): a KD-tree of the
target's triangle centroids, candidates tested with their normals and the exact
point-triangle distance (the slides' appendix), pruned by a lower bound of each
candidate's distance."""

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

#: Rounds of one candidate per point (in the order of their distance bounds) before the
#: rest that may still be nearer are tested at once.
_ROUNDS = 4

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
    centroids: np.ndarray
    radii: np.ndarray  # distance from each centroid to its farthest corner
    #: Per triangle (and vertex) the group a query point must belong to, to find its
    #: closest point there (pieces paired with pieces); None: any point anywhere.
    groups: np.ndarray | None = None
    vertex_groups: np.ndarray | None = None
    #: Per group, its triangles and a cKDTree of their centroids (made when first asked
    #: for: :func:`group_tree`).
    group_trees: dict = dataclasses.field(default_factory=dict, compare=False, repr=False)


def group_tree(surface: ClosestPointSurface, group: int) -> tuple[np.ndarray, object | None]:
    """The triangles of ``group`` on the surface, and a cKDTree of their centroids (None:
    the group has none)."""
    if group not in surface.group_trees:
        from scipy.spatial import cKDTree

        faces = np.flatnonzero(surface.groups == group)
        tree = cKDTree(surface.centroids[faces], **TREE_OPTIONS) if len(faces) else None
        surface.group_trees[group] = (faces, tree)
    return surface.group_trees[group]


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
        centroids=centroids,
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
        cost); the nearest wins (of equals, the nearer centroid's). "vertex": the
        nearest compatible target vertex (the original).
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
    # Candidates: the k triangles with the nearest centroids; the result is the valid
    # one whose exact closest point is nearest (of equals, the one of the nearer
    # centroid). Each candidate's distance is bounded below (_distance_bounds); they are
    # tested in the order of their bounds, a few rounds of one per point, then at once
    # all whose bound does not exceed the nearest distance so far: the rest cannot win.
    k = min(neighbours, len(surface.F))
    dist, faces = surface.centroid_tree.query(P, k=k, workers=query_workers(len(P)))
    dist, faces = dist.reshape(len(P), k), faces.reshape(len(P), k)
    normals = surface.normals[faces]
    good = np.einsum("ikj,ij->ik", normals, N) > min_cos
    if groups is not None:
        good &= surface.groups[faces] == groups[:, None]
    C, ok = _nearest_candidates(P, dist, faces, normals, good, surface)
    # No valid candidate (e.g. near a thin part whose nearest side faces away): look
    # further, four times as many candidates at a time; among the point's own group's
    # triangles only, when it has one (a template's eyelid behind a target's eyeball:
    # the nearest triangles of other groups are never candidates, however many).
    lost = np.flatnonzero(~ok)
    if len(lost) and k < min(len(surface.F), _MAX_CANDIDATES):
        if groups is None:
            C[lost], ok[lost] = closest_valid_points(
                P[lost], N[lost], surface, mode=mode, neighbours=4 * k, min_cos=min_cos)
        else:
            C[lost], ok[lost] = _within_groups(P[lost], N[lost], surface, groups[lost],
                                               4 * k, min_cos)
    return C, ok


def _within_groups(P: np.ndarray, N: np.ndarray, surface: ClosestPointSurface,
                   groups: np.ndarray, neighbours: int, min_cos: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`closest_valid_points` among each point's own group's triangles: of the
    ``neighbours`` with the nearest centroids, four times as many while none is valid (up
    to :data:`_MAX_CANDIDATES`, or the whole group). A loop over the groups the points
    are in (pieces lost near other pieces: a few), each vectorised."""
    C, ok = P.copy(), np.zeros(len(P), bool)
    for g in np.unique(groups):
        faces_g, tree = group_tree(surface, int(g))
        todo, k = np.flatnonzero(groups == g), neighbours
        while tree is not None and len(todo):
            k = min(k, len(faces_g))
            dist, near = tree.query(P[todo], k=k, workers=query_workers(len(todo)))
            dist, faces = dist.reshape(len(todo), k), faces_g[near.reshape(len(todo), k)]
            normals = surface.normals[faces]
            good = np.einsum("ikj,ij->ik", normals, N[todo]) > min_cos
            C[todo], ok[todo] = _nearest_candidates(P[todo], dist, faces, normals, good,
                                                    surface)
            if k >= min(len(faces_g), _MAX_CANDIDATES):
                break
            todo, k = todo[~ok[todo]], 4 * k
    return C, ok


def _nearest_candidates(
    P: np.ndarray, dist: np.ndarray, faces: np.ndarray, normals: np.ndarray, good: np.ndarray,
    surface: ClosestPointSurface,
) -> tuple[np.ndarray, np.ndarray]:
    """Per point, the closest point on the nearest of its ``good`` candidate triangles
    ``faces`` (centroids at ``dist``; of equals, the first) -> ``(C, ok)`` as
    :func:`closest_valid_points`, testing only those that bounds do not rule out."""
    k = faces.shape[1]
    lower = np.full(good.shape, np.inf)  # bounds of the good ones only: inf rules out
    gi, gj = np.nonzero(good)
    lower[gi, gj] = _distance_bounds(P[gi], dist[gi, gj], faces[gi, gj], normals[gi, gj],
                                     surface)
    order = np.argsort(lower, axis=1, kind="stable")
    d = np.full((len(P), k), np.inf)  # the tested candidates' distances
    at = np.zeros((len(P), k), np.int64)  # and where their closest points are in Q
    Q, tested = [], 0
    best = np.full(len(P), np.finfo(float).max)  # above any bound but inf (invalid)

    def test(i: np.ndarray, j: np.ndarray) -> None:
        nonlocal tested
        Qi = _closest_on(surface, P[i], faces[i, j])
        d[i, j] = np.linalg.norm(Qi - P[i], axis=1)
        at[i, j] = tested + np.arange(len(i))
        Q.append(Qi)
        tested += len(i)
        best[i] = np.minimum(best[i], d[i, j])  # i: each point once

    rows = np.arange(len(P))
    for r in range(min(k, _ROUNDS)):
        j = order[:, r]
        i = rows[lower[rows, j] <= best]
        test(i, j[i])
    if k > _ROUNDS:
        rest = np.zeros((len(P), k), bool)
        rest[rows[:, None], order[:, _ROUNDS:]] = True
        i, j = np.nonzero(rest & (lower <= best[:, None]))
        test(i, j)
    ok = good[rows, order[:, 0]]
    seed = rows[ok]
    win = np.argmin(d[seed], axis=1)  # the first of equals: the nearest centroid
    C = P.copy()
    C[seed] = np.concatenate(Q)[at[seed, win]]
    return C, ok


def _closest_on(surface: ClosestPointSurface, P: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = surface.F[faces]
    return closest_points_on_triangles(
        P, surface.V[tri[:, 0]], surface.V[tri[:, 1]], surface.V[tri[:, 2]]
    )


def _distance_bounds(
    P: np.ndarray, dist: np.ndarray, faces: np.ndarray, normals: np.ndarray,
    surface: ClosestPointSurface,
) -> np.ndarray:
    """Lower bounds of the distances from points ``P`` (c, 3) to their candidate
    triangles ``faces`` (c,) of ``normals`` (c, 3): the distance to the disk in the
    triangle's plane around its centroid (at ``dist``) that holds its corners, less a
    margin for rounding."""
    off_plane = np.abs(np.einsum("ij,ij->i", P - surface.centroids[faces], normals))
    in_plane = np.sqrt(np.maximum(dist * dist - off_plane * off_plane, 0.0))
    radii = surface.radii[faces]
    outside = np.maximum(in_plane - radii, 0.0)
    return np.sqrt(off_plane * off_plane + outside * outside) - 1e-9 * (dist + radii)

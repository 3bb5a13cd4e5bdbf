"""Mirror symmetry of a mesh: its plane of symmetry and the vertex each vertex mirrors to.

Used by the marker picker to propose the symmetric partner of a marker pair (a
left paw from a right one), and by the marker checks to name left-right mix-ups.
Works on vertex positions only, so it also finds the plane of a mesh whose two
halves are triangulated differently.

Method: the candidate planes pass through the vertices' centroid, normal to one
of their principal axes (PCA) or to one of the coordinate axes (a modelled
character is usually axis-aligned, and PCA axes mix when two spreads are alike).
Each candidate is refined a few times the way ICP refines a rigid fit: reflect
every vertex, pair it with the nearest vertex, and put the plane through the
midpoints of the pairs, normal to their mean difference. The candidate whose
reflection lands closest to the mesh wins, if it is close enough (or, when asked,
the first one that is ``good_enough``: most of the time goes to the wrong candidates).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from .geometry import bbox_diagonal

#: A plane is a plane of symmetry when the reflected vertices lie this close to the
#: mesh's vertices on average (a fraction of the bounding-box diagonal).
SYMMETRY_TOLERANCE = 0.01

#: Each candidate plane is refitted to its mirror pairs this many times at most.
_REFINE_STEPS = 6
#: Planes are fitted on at most this many vertices (a fixed, evenly spread subset);
#: the mirror map is then computed for all of them.
_FIT_POINTS = 2000
#: Candidate normals closer than this (|cos|) to one already tried are not tried again.
_SAME_DIRECTION = 0.985
#: Reflections are paired with vertices within this fraction of the bounding-box diagonal.
_REACH = 0.1
#: A candidate whose first reflection lands this many tolerances away (median) is dropped.
_HOPELESS = 20.0


@dataclasses.dataclass(frozen=True, eq=False)
class Symmetry:
    """A plane of mirror symmetry ``{x : (x - point) . normal = 0}``.

    Attributes
    ----------
    point : (3,) float array
    normal : (3,) float array
        Unit length.
    error : float
        Mean distance from a reflected vertex to the nearest vertex, as a fraction
        of the bounding-box diagonal (0 for an exact mirror image).
    mirror : (n,) int64 array
        The vertex nearest each vertex's reflection.
    """

    point: np.ndarray
    normal: np.ndarray
    error: float
    mirror: np.ndarray

    def reflect(self, V: np.ndarray) -> np.ndarray:
        """``V`` (k, 3) reflected in the plane."""
        V = np.asarray(V, np.float64)
        return V - 2.0 * ((V - self.point) @ self.normal)[:, None] * self.normal


def _reflect(V: np.ndarray, point: np.ndarray, normal: np.ndarray) -> np.ndarray:
    return V - 2.0 * ((V - point) @ normal)[:, None] * normal


def mirror_symmetry(V: np.ndarray, *, tolerance: float = SYMMETRY_TOLERANCE,
                    good_enough: float | None = None) -> Symmetry | None:
    """The plane of mirror symmetry of a point set, or None when it has none.

    Parameters
    ----------
    V : (n, 3) float array
        Vertex positions.
    tolerance : float
        Largest accepted mean mirror distance, as a fraction of the bounding-box diagonal.
    good_enough : float, optional
        Take the first candidate plane whose mean mirror distance (a fraction of the
        diagonal) is below this, instead of refining every candidate and keeping the
        best. The same plane for a shape with one plane of symmetry, found faster when
        an early candidate is right (the camel's 21887 vertices: 0.03 s instead of 0.14 s).

    Returns
    -------
    Symmetry or None

    Examples
    --------
    >>> V = np.array([[-1.0, 0, 0], [1, 0, 0], [-1, 1, 0], [1, 1, 0], [0, 2, 1]])
    >>> s = mirror_symmetry(V)
    >>> np.abs(s.normal).round(6).tolist(), s.mirror.tolist()
    ([1.0, 0.0, 0.0], [1, 0, 3, 2, 4])
    """
    V = np.asarray(V, np.float64)
    if len(V) < 2:
        return None
    diag = bbox_diagonal(V)
    if diag == 0:
        return None
    tree = cKDTree(V)
    centre = V.mean(axis=0)
    P = V[:: max(1, len(V) // _FIT_POINTS)]
    _, axes = np.linalg.eigh(np.cov((V - centre).T))
    candidates: list[np.ndarray] = []
    for c in np.concatenate([axes.T, np.eye(3)]):
        if all(abs(c @ d) < _SAME_DIRECTION for d in candidates):
            candidates.append(c)
    # Reflections farther than this from every vertex pair with nothing (and are cheap
    # to query): a plane that sends most vertices that far is not the one.
    reach = _REACH * diag
    best: tuple[float, np.ndarray, np.ndarray] | None = None
    for normal in candidates:
        point = centre.copy()
        for step in range(_REFINE_STEPS):
            dist, mirror = tree.query(_reflect(P, point, normal), distance_upper_bound=reach)
            found = np.isfinite(dist)
            if found.mean() < 0.5 or (step == 0 and np.median(dist) > _HOPELESS * tolerance
                                      * diag):
                break
            # Pairs (i, mirror[i]) straddle the plane: their differences are along the
            # normal, their midpoints on the plane. Vertices on the plane pair with
            # themselves and say nothing about the normal.
            Q, partner = P[found], V[mirror[found]]
            D = Q - partner
            D *= np.sign(D @ normal)[:, None]
            if not np.any(D):
                break
            new = D.sum(axis=0)
            new /= np.linalg.norm(new)
            point = 0.5 * (Q + partner).mean(axis=0)
            if np.allclose(new, normal, atol=1e-12):
                break
            normal = new
        dist, _ = tree.query(_reflect(P, point, normal), distance_upper_bound=reach)
        error = float(np.where(np.isfinite(dist), dist, reach).mean()) / diag
        if best is None or error < best[0]:
            best = (error, point, normal)
        if good_enough is not None and error < good_enough:
            break
    _, point, normal = best
    dist, mirror = tree.query(_reflect(V, point, normal))
    error = float(dist.mean()) / diag
    if error > tolerance:
        return None
    return Symmetry(point=point, normal=normal, error=error, mirror=mirror.astype(np.int64))


def mirrored_pairs(markers: np.ndarray, source: Symmetry, target: Symmetry) -> np.ndarray:
    """The mirror images of marker pairs that are not in ``markers`` yet, (j, 2): the pair
    ``(s, t)`` mirrors to ``(source.mirror[s], target.mirror[t])``. Pairs on the plane
    (their own image) and images whose source vertex is already used are left out, as
    the marker picker's mirror-all does.

    Examples
    --------
    >>> plane = Symmetry(point=np.zeros(3), normal=np.eye(3)[0], error=0.0,
    ...                  mirror=np.array([1, 0, 2]))
    >>> mirrored_pairs(np.array([[0, 0], [2, 2]]), plane, plane).tolist()
    [[1, 1]]
    """
    M = np.asarray(markers, np.int64).reshape(-1, 2)
    images = np.stack([source.mirror[M[:, 0]], target.mirror[M[:, 1]]], axis=1)
    new = ~np.isin(images[:, 0], M[:, 0])
    images = images[new]
    _, first = np.unique(images[:, 0], return_index=True)
    return images[np.sort(first)]

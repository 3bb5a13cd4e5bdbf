"""Triangle correspondence: deform the source into the target's shape, then match.

Paper Sec. 5. The source is deformed by minimising
``w_S E_S + w_I E_I + w_C E_C`` subject to the markers (source marker vertex =
target marker vertex), with progressive closest-point iterations (w_C from 0 up
the schedule). Triangles of the deformed source and the target are then matched
by centroid distance with compatible normals, both ways.

A mesh of many connected pieces (a whole head: skin, eyeballs, teeth, lashes)
needs markers only on the pieces the user chooses (commonly the face): the
marked pieces are deformed with the markers, each pulled only towards the target
pieces its markers land on; every other source piece is carried along with the
marked surface around it, paired with a target piece (:mod:`deftransfer.pieces`),
fitted to that piece alone and matched with its triangles only.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
import scipy.sparse as sp

from .errors import MarkerError, MeshError
from .geometry import (
    closest_points_on_triangles,
    degenerate_triangles,
    face_normals,
    frame_inverses,
    surface_size,
    triangle_adjacency,
    triangle_centroids,
    vertex_normals,
)
from .linalg import FixedSolver
from .mesh import Parts
from .pieces import (
    MeshPieces,
    PieceMap,
    carried_pieces,
    covered_pieces,
    marked_pairs,
    mesh_pieces,
    piece_map,
    piece_shapes,
    single_piece_map,
)
from .settings import (
    DEGENERATE_AREA,
    MATCH_CANDIDATES,
    PIECE_HOLD,
    WARM_START_BACKENDS,
    WARM_START_MIN_SIZE,
    WARM_START_MIN_WEIGHT,
    WARM_START_RATIO,
    Settings,
)
from .similarity import Similarity, rest_similarity
from .sparse_operators import expand3, frame_operator, pair_laplacian, stacked_transposes
from .validate import checked_markers, checked_mesh

#: Progress callback: ``(done, total, message)``.
Progress = Callable[[int, int, str], None]


@dataclasses.dataclass(frozen=True, eq=False)
class Correspondence:
    """The result of :func:`correspond`.

    Attributes
    ----------
    pairs : (k, 2) int64 array
        ``(source triangle, target triangle)`` pairs, many-to-many, sorted.
    V_source_deformed : (n_s, 3) float array
        The source after the last closest-point iteration (in the target's shape).
    markers : (j, 2) int64 array
        The ``(source vertex, target vertex)`` markers used.
    settings : Settings
    similarity : Similarity
        The rest-pose similarity fitted to the markers, source -> target.
    stats : dict
        Per-iteration closest-point distances and the matching counts; the backend,
        and per step the warm-started PCG iterations (None: the step was factorised).
    timings : dict
        Seconds spent deforming and matching (not recorded in files, which stay
        byte-identical for equal inputs).
    pieces : PieceMap or None
        Which connected piece of the source is which of the target
        (:class:`deftransfer.pieces.PieceMap`: per-vertex piece labels on both
        sides, the ``(source piece, target piece)`` pairs, names, warnings); every
        triangle pair joins a source piece with its counterpart.
    """

    pairs: np.ndarray
    V_source_deformed: np.ndarray
    markers: np.ndarray
    settings: Settings
    stats: dict
    similarity: Similarity = dataclasses.field(default_factory=Similarity)
    timings: dict = dataclasses.field(default_factory=dict)
    pieces: PieceMap | None = None


def _workers(n_queries: int) -> int:
    """KD-tree query threads: both cores for large batches; one for small ones, where
    starting threads costs more than it saves."""
    return -1 if n_queries >= 2000 else 1


#: The closest-point search looks no further than this many triangles for a point.
_MAX_CANDIDATES = 1024

#: KD-tree options: sliding-midpoint splits without node compaction build and
#: query faster on mesh points than the defaults (24 vs 35 ms for the horse's
#: vertices against the camel's triangles); results are the same.
_TREE = {"balanced_tree": False, "compact_nodes": False}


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
        tree=cKDTree(V, **_TREE),
        centroid_tree=cKDTree(centroids, **_TREE),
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
        _, nearest = surface.tree.query(P, k=k, workers=_workers(len(P)))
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
    dist, faces = surface.centroid_tree.query(P, k=k, workers=_workers(len(P)))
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


def match_triangles(
    *,
    V_source: np.ndarray,
    F_source: np.ndarray,
    V_target: np.ndarray,
    F_target: np.ndarray,
    max_distance: float,
    min_cos: float = 0.0,
    candidates: int = MATCH_CANDIDATES,
) -> np.ndarray:
    """Match triangles by closest centroid with compatible normals, both ways (paper Sec. 5).

    Every source triangle is paired with the nearest target triangle whose
    normal is compatible (``dot > min_cos``) and whose centroid is within
    ``max_distance``, and every target triangle likewise with a source triangle.
    The search is exact: ``candidates`` is only where it starts.

    Returns
    -------
    (k, 2) int64 array
        Unique ``(source triangle, target triangle)`` pairs, sorted.
    """

    def nearest_compatible(Ca, Na, Cb, Nb, tree_b, k):
        """Per row of Ca: index into Cb of the first compatible candidate (-1: none),
        and whether all k candidates were in range (more may exist beyond them)."""
        k = min(k, len(Cb))
        dist, idx = tree_b.query(Ca, k=k, distance_upper_bound=max_distance,
                                 workers=_workers(len(Ca)))
        dist, idx = dist.reshape(len(Ca), k), idx.reshape(len(Ca), k)
        found = np.isfinite(dist)
        idx = np.where(found, idx, 0)
        good = found & (np.einsum("ikj,ij->ik", Nb[idx], Na) > min_cos)
        first = np.argmax(good, axis=1)
        rows = np.arange(len(Ca))
        return np.where(good[rows, first], idx[rows, first], -1), found[:, -1]

    def one_way(Ca, Na, Cb, Nb, tree_b):
        # Few candidates settle almost every triangle; the rest are asked again with
        # four times as many until a compatible one is found or the candidates leave
        # the cut-off: exactly the nearest compatible triangle within it.
        k = min(candidates, len(Cb))
        best, more = nearest_compatible(Ca, Na, Cb, Nb, tree_b, k)
        again = np.flatnonzero((best < 0) & more)
        while len(again) and k < len(Cb):
            k = min(4 * k, len(Cb))
            found, still = nearest_compatible(Ca[again], Na[again], Cb, Nb, tree_b, k)
            best[again] = found
            again = again[(found < 0) & still]
        rows = np.flatnonzero(best >= 0)
        return rows, best[rows]

    from scipy.spatial import cKDTree

    Cs, Ns = triangle_centroids(V_source, F_source), face_normals(V_source, F_source)
    Ct, Nt = triangle_centroids(V_target, F_target), face_normals(V_target, F_target)
    s1, t1 = one_way(Cs, Ns, Ct, Nt, cKDTree(Ct, **_TREE))
    t2, s2 = one_way(Ct, Nt, Cs, Ns, cKDTree(Cs, **_TREE))
    pairs = np.stack([np.r_[s1, s2], np.r_[t1, t2]], axis=1).astype(np.int64)
    return np.unique(pairs, axis=0) if len(pairs) else pairs.reshape(0, 2)


def correspond(
    *,
    V_source: np.ndarray,
    F_source: np.ndarray,
    V_target: np.ndarray,
    F_target: np.ndarray,
    markers: np.ndarray,
    settings: Settings | None = None,
    progress: Progress | None = None,
    names: tuple[str, str] = ("source", "target"),
    warm_start: bool | None = None,
    parts_source: Parts | None = None,
    parts_target: Parts | None = None,
) -> Correspondence:
    """Compute the triangle correspondence between a source and a target mesh.

    Parameters
    ----------
    V_source : (n_s, 3) float array
    F_source : (m_s, 3) int array
    V_target : (n_t, 3) float array
    F_target : (m_t, 3) int array
    markers : (k, 2) int array
        ``(source vertex, target vertex)`` pairs, 0-based; at least 3, not all on a line.
        They may all lie on one piece of a mesh of many (the face of a whole head).
    settings : Settings, optional
    progress : callable, optional
        Called as ``progress(done, total, message)`` after each iteration.
    names : (str, str)
        What to call the meshes in error messages (e.g. their file names).
    warm_start : bool, optional
        Solve the later closest-point steps by warm-started PCG (see
        :func:`deformed_source`); default: where it pays (SuperLU, from
        :data:`~deftransfer.settings.WARM_START_MIN_SIZE` unknowns).
    parts_source, parts_target : Parts, optional
        The meshes' named parts (:attr:`deftransfer.mesh.Mesh.parts`): their names
        pair the unmarked pieces where both sides use them.

    Returns
    -------
    Correspondence
        With its :class:`~deftransfer.pieces.PieceMap`; the map's warnings (parts
        without counterpart, ties) are the caller's to show.

    Raises
    ------
    MeshError, MarkerError
        Malformed arrays, markers out of range or degenerate (fewer than 3, or on
        one line), or no marker on a triangle of the source.

    Notes
    -----
    Paper Sec. 5, Eq. 11-14, in three steps: the rest-pose similarity fitted to
    the markers maps the source into the target's frame and size (so E_I means
    "no deformation beyond the similarity", and the result does not depend on
    either mesh's frame or units); :func:`deformed_source` then runs the
    progressive closest-point iterations; :func:`match_triangles` pairs the
    triangles. Markers are hard constraints, eliminated from the unknowns.

    On a mesh of several connected pieces the source pieces holding markers are
    deformed so, each pulled only towards the target pieces its markers land on (and
    the target pieces left without counterpart that its surface covers,
    :func:`deftransfer.pieces.covered_pieces`: a target cut in two where the source
    is one surface; the deformation is then solved again with them).
    Every other piece is then carried by the similarity of the marked surface
    around it (:func:`deftransfer.pieces.carried_pieces`), paired with a target
    piece (:func:`deftransfer.pieces.piece_map`), scaled and moved onto it, and
    fitted to it alone by the same closest-point iterations (those with ``w_C > 0``;
    its carried shape is E_I's reference). Triangles are matched within each pair
    of pieces only: a tooth's with a tooth's. A single surface on both sides takes
    exactly the one-surface path.
    """
    settings = settings or Settings()
    V_source, F_source = checked_mesh(V_source, F_source, names[0])
    V_target, F_target = checked_mesh(V_target, F_target, names[1])
    markers = checked_markers(markers, n_source=len(V_source), n_target=len(V_target))
    t0 = time.perf_counter()

    keep_s = np.flatnonzero(~degenerate_triangles(V_source, F_source))
    keep_t = np.flatnonzero(~degenerate_triangles(V_target, F_target))
    for name, keep in zip(names, (keep_s, keep_t), strict=True):
        if len(keep) == 0:
            raise MeshError(
                f"{name}: every triangle has zero area (or is a sliver flatter than "
                f"{DEGENERATE_AREA:g} of its longest edge); deftransfer needs a surface"
            )
    Fs, Ft = F_source[keep_s], F_target[keep_t]
    src = mesh_pieces(len(V_source), F_source, keep_s, _checked_parts(parts_source, F_source))
    tgt = mesh_pieces(len(V_target), F_target, keep_t, _checked_parts(parts_target, F_target))
    if (src.labels[markers[:, 0]] < 0).all():
        raise MarkerError(
            f"markers: none of the {len(markers)} source marker vertices lies on a triangle of "
            f"{names[0]}; put markers on the surface"
        )
    rest = rest_similarity(V_source[markers[:, 0]], V_target[markers[:, 1]],
                           rotation=settings.rotation)
    similarity = rest.similarity
    V_aligned = similarity.apply(V_source)
    # The marked pieces, each with the target pieces its markers land on.
    by_markers = marked_pairs(src, tgt, markers)
    marked = np.zeros(src.count, bool)
    marked[src.labels[markers[:, 0]][src.labels[markers[:, 0]] >= 0]] = True
    single = src.count == 1 and tgt.count == 1
    on_marked = marked[src.of_triangle[keep_s]]
    covered = np.zeros((0, 2), np.int64)
    for attempt in range(2):  # again only if target pieces joined the marked surface
        groups = (None if single
                  else paired_groups(src, tgt, np.concatenate([by_markers, covered]), Ft))
        # Lengths are in units of the marked surface's counterpart (the whole target for
        # one surface): a part the target has and the source lacks (a hat) changes nothing
        # else.
        size = surface_size(V_target, Ft if single else Ft[groups[1] >= 0])
        V_deformed, history, timings = deformed_source(
            V_source=V_aligned, F_source=Fs[on_marked], V_target=V_target, F_target=Ft,
            markers=markers[src.labels[markers[:, 0]] >= 0], settings=settings,
            progress=progress if attempt == 0 else None, warm_start=warm_start, groups=groups,
            size=size,
        )
        if single:
            pieces = single_piece_map(src, tgt)
            break
        V_deformed, pieces, fit_history = _fitted_pieces(
            V_aligned=V_aligned, V_deformed=V_deformed, F_source=F_source, keep_s=keep_s,
            V_target=V_target, F_target=F_target, keep_t=keep_t, src=src, tgt=tgt,
            markers=markers, marked=marked, settings=settings, size=size, covered=covered,
        )
        history = history + fit_history
        if attempt == 0:
            covered = covered_pieces(V_source=V_aligned, F_source=F_source, source=src,
                                     marked=marked, V_target=V_target, F_target=F_target,
                                     target=tgt, lone=np.flatnonzero(pieces.target_piece_map < 0))
        if not len(covered):
            break
    t_match = time.perf_counter()
    pairs = _piece_triangle_pairs(pieces, V_deformed=V_deformed, F_source=F_source,
                                  keep_s=keep_s, src=src, V_target=V_target, F_target=F_target,
                                  keep_t=keep_t, tgt=tgt, settings=settings, size=size)
    timings.update(deformation=t_match - t0, matching=time.perf_counter() - t_match)
    stats = {
        "iterations": history,
        "pairs": len(pairs),
        "source_triangles_matched": len(np.unique(pairs[:, 0])),
        "target_triangles_matched": len(np.unique(pairs[:, 1])),
        "source_triangles": len(F_source),
        "target_triangles": len(F_target),
        "degenerate_source_triangles": len(F_source) - len(Fs),
        "degenerate_target_triangles": len(F_target) - len(Ft),
        "backend": timings.pop("backend"),
        "pcg_iterations": timings.pop("pcg_iterations"),
        "similarity": {"scale": similarity.scale, "rotation_degrees": similarity.angle_degrees},
        "rotation": rest.to_dict(),
    }
    if not single:
        stats["pieces"] = {"summary": pieces.summary(), "source": src.count,
                           "target": tgt.count, "warnings": list(pieces.warnings)}
    return Correspondence(
        pairs=pairs, V_source_deformed=V_deformed, markers=markers, settings=settings,
        stats=stats, similarity=similarity, timings=timings, pieces=pieces,
    )


def _checked_parts(parts: Parts | None, F: np.ndarray) -> Parts | None:
    if parts is not None and len(parts.of_triangle) != len(F):
        raise MeshError(f"the parts name {len(parts.of_triangle)} triangles, the mesh has "
                        f"{len(F)}")
    return parts


def paired_groups(src: MeshPieces, tgt: MeshPieces, pairs: np.ndarray, Ft: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Groups of paired pieces (the connected sets of the piece pairs ``pairs``): each
    source vertex's and each target triangle's (of ``Ft``) group, -1 for pieces no pair
    joins. A source vertex finds its closest points in its group only."""
    from scipy.sparse.csgraph import connected_components

    p_s = src.count
    n = p_s + tgt.count
    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], p_s + pairs[:, 1])), shape=(n, n))
    _, group = connected_components(graph, directed=False)
    paired = np.zeros(n, bool)
    paired[pairs[:, 0]] = True
    paired[p_s + pairs[:, 1]] = True
    group = np.where(paired, group, -1)
    vertex = np.where(src.labels >= 0, group[np.maximum(src.labels, 0)], -1)
    triangle = group[p_s + tgt.labels[Ft[:, 0]]]
    return vertex, triangle


def _fitted_pieces(
    *, V_aligned: np.ndarray, V_deformed: np.ndarray, F_source: np.ndarray,
    keep_s: np.ndarray, V_target: np.ndarray, F_target: np.ndarray, keep_t: np.ndarray,
    src: MeshPieces, tgt: MeshPieces, markers: np.ndarray, marked: np.ndarray,
    settings: Settings, size: float, covered: np.ndarray,
) -> tuple[np.ndarray, PieceMap, list[dict]]:
    """The unmarked source pieces carried, paired and fitted to their counterparts
    (see :func:`correspond`'s Notes): the deformed source, the piece map, and the
    fit's closest-point records."""
    Fs, Ft = F_source[keep_s], F_target[keep_t]
    on_marked = marked[src.of_triangle[keep_s]]
    surface = np.unique(Fs[on_marked])
    unmarked = np.flatnonzero(~marked)
    V, _ = carried_pieces(V_rest=V_aligned, V_deformed=V_deformed, pieces=src,
                          moving=unmarked, surface_vertices=surface, F=F_source)
    pieces = piece_map(source=src, target=tgt, V_source=V, F_source=F_source,
                       V_target=V_target, F_target=F_target, markers=markers, covered=covered)
    fitted = pieces.pairs[~pieces.marked[pieces.pairs[:, 0]]]
    if not len(fitted):
        return V, pieces, []
    # Each piece scaled and moved onto its counterpart (centroid and size), then fitted.
    cs, rs = piece_shapes(V, F_source, src.of_triangle, src.count)
    ct, rt = piece_shapes(V_target, F_target, tgt.of_triangle, tgt.count)
    for p, q in fitted.tolist():  # one per piece pair
        at = src.vertices(p)
        V[at] = ct[q] + (rt[q] / rs[p]) * (V[at] - cs[p])
    on_fitted = np.isin(src.of_triangle[keep_s], fitted[:, 0])
    schedule = tuple(w for w in settings.w_closest if w > 0)
    V_fit, history, _ = deformed_source(
        V_source=V, F_source=Fs[on_fitted], V_target=V_target, F_target=Ft,
        markers=np.zeros((0, 2), np.int64), settings=settings,
        groups=paired_groups(src, tgt, fitted, Ft), schedule=schedule, warm_start=False,
        size=size,
    )
    moved = np.isin(src.labels, fitted[:, 0])
    V[moved] = V_fit[moved]
    for record in history:
        record["pieces"] = True
    return V, pieces, history


def _piece_triangle_pairs(
    pieces: PieceMap, *, V_deformed: np.ndarray, F_source: np.ndarray, keep_s: np.ndarray,
    src: MeshPieces, V_target: np.ndarray, F_target: np.ndarray, keep_t: np.ndarray,
    tgt: MeshPieces, settings: Settings, size: float,
) -> np.ndarray:
    """The triangle pairs, matched within each group of paired pieces (source pieces
    that share a counterpart are matched together), as indices into the full meshes."""
    match = {
        "max_distance": settings.match_max_distance * size,
        "min_cos": float(np.cos(np.radians(settings.max_normal_angle))),
    }
    if len(pieces.pairs) == 0:
        return np.zeros((0, 2), np.int64)
    vertex_group, t_group = paired_groups(src, tgt, pieces.pairs, F_target[keep_t])
    s_group = vertex_group[F_source[keep_s, 0]]
    paired = np.unique(t_group[t_group >= 0])
    out = []
    for g in paired.tolist():  # one matching per group of pieces
        s_tri, t_tri = keep_s[s_group == g], keep_t[t_group == g]
        if not len(s_tri) or not len(t_tri):
            continue
        found = match_triangles(V_source=V_deformed, F_source=F_source[s_tri],
                                V_target=V_target, F_target=F_target[t_tri], **match)
        out.append(np.stack([s_tri[found[:, 0]], t_tri[found[:, 1]]], axis=1))
    pairs = np.concatenate(out) if out else np.zeros((0, 2), np.int64)
    return np.unique(pairs, axis=0) if len(pairs) else pairs.reshape(0, 2)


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
    if solver is None:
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

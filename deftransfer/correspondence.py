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

import numpy as np
import scipy.sparse as sp

from .closest_points import TREE_OPTIONS, query_workers
from .deformation import Progress, deformed_source
from .errors import MarkerError, MeshError
from .geometry import (
    degenerate_triangles,
    face_normals,
    surface_size,
    triangle_centroids,
    unique_pairs,
)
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
from .settings import DEGENERATE_AREA, MATCH_CANDIDATES, Settings
from .similarity import Similarity, rest_similarity
from .validate import checked_markers, checked_mesh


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
                                 workers=query_workers(len(Ca)))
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
    s1, t1 = one_way(Cs, Ns, Ct, Nt, cKDTree(Ct, **TREE_OPTIONS))
    t2, s2 = one_way(Ct, Nt, Cs, Ns, cKDTree(Cs, **TREE_OPTIONS))
    pairs = np.stack([np.r_[s1, s2], np.r_[t1, t2]], axis=1).astype(np.int64)
    return unique_pairs(pairs)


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
        :func:`deftransfer.deformation.deformed_source`); default: where it pays (SuperLU, from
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
    either mesh's frame or units); :func:`deftransfer.deformation.deformed_source` then runs the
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
    return unique_pairs(pairs)

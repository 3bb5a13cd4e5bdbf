"""The pieces of a mesh of many parts, and which source piece is which target piece.

A whole head is not one surface: eyeballs, 32 teeth, gums, lash strips are each a
connected piece of their own. Correspondence (:mod:`deftransfer.correspondence`)
deforms the pieces that hold markers with the markers; every other source piece
is carried along with the marked surface around it (:func:`carried_pieces`),
paired with a target piece (:func:`piece_map`: by name where the names pair up,
else by size and place after the carry), fitted to it, and its triangles matched
with that piece's only.

A piece is a connected component of a mesh's (non-degenerate) triangles; its name
is the name of the part (:class:`deftransfer.mesh.Parts`: an OBJ file's object,
group or material) most of its triangles belong to.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from .errors import MarkerError
from .geometry import (
    closest_points_on_triangles,
    face_normals,
    triangle_centroids,
    unique_pairs,
    vertex_components,
)
from .mesh import Parts
from .settings import PIECE_CARRY_RADIUS, PIECE_COVER, PIECE_MATCH_MAX_COST, PIECE_TIE
from .similarity import Similarity, fit_similarity


@dataclasses.dataclass(frozen=True, eq=False)
class MeshPieces:
    """The connected pieces of one mesh.

    Attributes
    ----------
    labels : (n,) int64 array
        Piece of every vertex, -1 for a vertex in no (non-degenerate) triangle.
    of_triangle : (m,) int64 array
        Piece of every triangle (of the triangles given), -1 for one left out.
    names : tuple of str
        Per piece, the name of the part most of its triangles are in ("" without parts).
    """

    labels: np.ndarray
    of_triangle: np.ndarray
    names: tuple[str, ...]

    @property
    def count(self) -> int:
        return len(self.names)

    @functools.cached_property
    def _vertex_lists(self) -> list[np.ndarray]:
        order = np.argsort(self.labels, kind="stable")
        ends = np.searchsorted(self.labels[order], np.arange(self.count + 1) - 0.5)
        return [order[a:b] for a, b in zip(ends[:-1], ends[1:], strict=True)]

    @functools.cached_property
    def _triangle_lists(self) -> list[np.ndarray]:
        order = np.argsort(self.of_triangle, kind="stable")
        ends = np.searchsorted(self.of_triangle[order], np.arange(self.count + 1) - 0.5)
        return [order[a:b] for a, b in zip(ends[:-1], ends[1:], strict=True)]

    def vertices(self, piece: int) -> np.ndarray:
        """The vertices of ``piece``, ascending (sorted once for all pieces: a mesh of
        thousands of pieces costs no pass over every vertex per piece)."""
        return self._vertex_lists[piece]

    def triangles(self, piece: int) -> np.ndarray:
        """The triangles of ``piece``, ascending."""
        return self._triangle_lists[piece]

    @property
    def labels_text(self) -> tuple[str, ...]:
        """Per piece, what messages call it: its name, numbered where a part holds
        several pieces ("M_Teeth 3/32"), "piece 4" where there are no names."""
        names = self.names
        total = {n: names.count(n) for n in set(names)}
        seen: dict[str, int] = {}
        out = []
        for i, n in enumerate(names):
            seen[n] = seen.get(n, 0) + 1
            if not n:
                out.append(f"piece {i + 1}")
            elif total[n] > 1:
                out.append(f"{n} {seen[n]}/{total[n]}")
            else:
                out.append(n)
        return tuple(out)


@dataclasses.dataclass(frozen=True, eq=False)
class PairedMeshes:
    """A source and a target mesh with their correspondence, as a transfer holds them.

    What a transfer's rigid pieces (:mod:`deftransfer.rigid`) and contacts
    (:mod:`deftransfer.contacts`) both start from; each mesh's connected pieces are
    found once for both.

    Attributes
    ----------
    V_source, F_source, V_target, F_target : arrays
        The reference meshes.
    pairs : (k, 2) int array
        The kept correspondence pairs ``(source triangle, target triangle)``.
    source_parts, target_parts : Parts or None
        The meshes' named parts.
    """

    V_source: np.ndarray
    F_source: np.ndarray
    V_target: np.ndarray
    F_target: np.ndarray
    pairs: np.ndarray
    source_parts: Parts | None = None
    target_parts: Parts | None = None

    @functools.cached_property
    def source_components(self) -> tuple[int, np.ndarray]:
        """The source's pieces over all its triangles: their count and every vertex's
        (:func:`deftransfer.geometry.vertex_components`)."""
        return vertex_components(len(self.V_source), self.F_source)

    @functools.cached_property
    def target_components(self) -> tuple[int, np.ndarray]:
        """The target's pieces, as :attr:`source_components`."""
        return vertex_components(len(self.V_target), self.F_target)


def mesh_pieces(n: int, F: np.ndarray, keep: np.ndarray, parts: Parts | None) -> MeshPieces:
    """The connected pieces of the triangles ``F[keep]`` of a mesh with ``n`` vertices.

    Pieces are numbered by their lowest vertex, so the numbering follows the
    file's vertex order, not the traversal.

    Parameters
    ----------
    F : (m, 3) int array
    keep : (k,) int array
        The triangles to use (e.g. the non-degenerate ones).
    parts : Parts or None
        The mesh's named parts (one name per triangle of ``F``).
    """
    Fk = F[keep]
    _, comp = vertex_components(n, Fk)
    in_faces = np.zeros(n, bool)
    in_faces[Fk.ravel()] = True
    used = np.unique(comp[in_faces])  # components numbered by lowest vertex already
    # connected_components numbers by first vertex met in index order: relabel to be sure.
    first = np.full(comp.max() + 1, n)
    np.minimum.at(first, comp[in_faces], np.flatnonzero(in_faces))
    order = used[np.argsort(first[used], kind="stable")]
    relabel = np.full(comp.max() + 1, -1)
    relabel[order] = np.arange(len(order))
    labels = np.where(in_faces, relabel[comp], -1).astype(np.int64)
    of_triangle = np.full(len(F), -1, np.int64)
    of_triangle[keep] = labels[Fk[:, 0]]
    if parts is None:
        names = ("",) * len(order)
    else:
        # Each piece's most used part (ties: the first named), without a pieces x parts table.
        combo, count = np.unique(of_triangle[keep] * len(parts.names)
                                 + parts.of_triangle[keep], return_counts=True)
        piece, part = np.divmod(combo, len(parts.names))
        best = np.lexsort((part, -count, piece))
        first = best[np.r_[True, piece[best][1:] != piece[best][:-1]]]
        names = tuple(parts.names[i] for i in part[first].tolist())
    return MeshPieces(labels=labels, of_triangle=of_triangle, names=names)


@dataclasses.dataclass(frozen=True, eq=False)
class PieceMap:
    """Which connected piece of the source corresponds to which of the target.

    Attributes
    ----------
    source_labels : (n_s,) int64 array
        Source piece of every source vertex (-1: in no triangle).
    target_labels : (n_t,) int64 array
        Target piece of every target vertex (-1: in no triangle).
    source_names, target_names : tuple of str
        Per piece, its part's name ("" where the mesh names no parts).
    pairs : (k, 2) int64 array
        ``(source piece, target piece)`` pairs, sorted. A marked source piece pairs
        with every target piece its markers land on; any other with at most one.
    how : tuple of str
        Per pair, how it was made: "markers", "surface" (a target piece without
        counterpart that a marked source surface covers), "name" (the only pieces of that
        name on both sides), "name+place" (a part of several pieces on both sides, such as the
        teeth: paired by size and place within the name) or "place".
    marked : (p_s,) bool array
        Source pieces holding a marker (deformed with the markers).
    warnings : tuple of str
        Pieces without counterpart on either side, and pieces that matched two target
        pieces equally well (saying which was chosen).
    """

    source_labels: np.ndarray
    target_labels: np.ndarray
    source_names: tuple[str, ...]
    target_names: tuple[str, ...]
    pairs: np.ndarray
    how: tuple[str, ...]
    marked: np.ndarray
    warnings: tuple[str, ...] = ()

    @property
    def piece_map(self) -> np.ndarray:
        """(p_s,) int64: per source piece its (first) target piece, -1 for none."""
        out = np.full(len(self.source_names), -1, np.int64)
        out[self.pairs[::-1, 0]] = self.pairs[::-1, 1]
        return out

    @property
    def target_piece_map(self) -> np.ndarray:
        """(p_t,) int64: per target piece its (first) source piece, -1 for none."""
        out = np.full(len(self.target_names), -1, np.int64)
        out[self.pairs[::-1, 1]] = self.pairs[::-1, 0]
        return out

    def labels(self, side: str) -> tuple[str, ...]:
        """What messages call each piece of ``side`` ("source" or "target")."""
        names = self.source_names if side == "source" else self.target_names
        return MeshPieces(np.zeros(0, np.int64), np.zeros(0, np.int64), names).labels_text

    def by_name(self) -> list[str]:
        """The map in short, one line per source part name (its pieces together):
        ``"M_Teeth (32) -> M_Teeth (32), by name+place"``, ``"hat -> none"``; then the
        target parts no source piece pairs with."""
        lines = []
        seen: dict[str, list[int]] = {}
        for i, n in enumerate(self.source_names):
            seen.setdefault(n, []).append(i)
        t_text = self.labels("target")

        def counted(name: str, k: int) -> str:
            return (name or "unnamed") + (f" ({k})" if k > 1 else "")

        for n, members in seen.items():
            at = np.flatnonzero(np.isin(self.pairs[:, 0], members))
            if not len(at):
                lines.append(f"{counted(n, len(members))} -> none")
                continue
            targets = np.unique(self.pairs[at, 1])
            t_names = dict.fromkeys(self.target_names[j] for j in targets.tolist())
            if len(targets) == 1 or "" in t_names:
                where = ", ".join(t_text[j] for j in targets.tolist()[:4])
                where += ", ..." if len(targets) > 4 else ""
            else:
                where = ", ".join(counted(t, sum(self.target_names[j] == t for j in targets))
                                  for t in t_names)
            how = ", ".join(dict.fromkeys(self.how[k] for k in at.tolist()))
            missing = len(members) - len(np.unique(self.pairs[at, 0]))
            lines.append(f"{counted(n, len(members))} -> {where}, by {how}"
                         + (f" ({missing} without counterpart)" if missing else ""))
        lone = np.setdiff1d(np.arange(len(self.target_names)), self.pairs[:, 1])
        if len(lone):
            lines.append("none -> " + ", ".join(t_text[j] for j in lone.tolist())
                         + " (target parts without counterpart)")
        return lines

    def summary(self) -> str:
        """One line: how many pieces paired, and how."""
        how = {h: self.how.count(h) for h in dict.fromkeys(self.how)}
        unpaired_s = int((self.piece_map < 0).sum())
        unpaired_t = int((self.target_piece_map < 0).sum())
        text = (f"{len(self.source_names)} source pieces -> {len(self.target_names)} target "
                f"pieces: " + ", ".join(f"{k} by {h}" for h, k in how.items()))
        if unpaired_s or unpaired_t:
            text += f"; without counterpart: {unpaired_s} source, {unpaired_t} target"
        return text

    def to_dict(self) -> dict:
        """The map as JSON-ready lists (for pages and files)."""
        return {"source_names": list(self.source_names), "target_names": list(self.target_names),
                "pairs": self.pairs.tolist(), "how": list(self.how),
                "marked": self.marked.tolist(), "warnings": list(self.warnings)}


def single_piece_map(source: MeshPieces, target: MeshPieces) -> PieceMap:
    """The map of two one-piece meshes (a single surface each): the one pair."""
    return PieceMap(
        source_labels=source.labels, target_labels=target.labels,
        source_names=source.names, target_names=target.names,
        pairs=np.zeros((1, 2), np.int64), how=("markers",), marked=np.ones(1, bool),
    )


def covered_pieces(
    *, V_source: np.ndarray, F_source: np.ndarray, source: MeshPieces, marked: np.ndarray,
    V_target: np.ndarray, F_target: np.ndarray, target: MeshPieces, lone: np.ndarray,
) -> np.ndarray:
    """Target pieces without counterpart that a marked source surface covers.

    A target piece ``lone`` is covered when the median distance of its vertices to
    the nearest vertex of the marked source pieces (``V_source``: in the target's
    frame, by the markers' similarity) is at most
    :data:`~deftransfer.settings.PIECE_COVER` of its size (:func:`piece_shapes`): a
    target cut in two where the source is one surface, a neck modelled apart from a
    face. It pairs with the marked piece nearest most of its vertices. A hat or a
    prop away from the surface is not covered.

    Returns
    -------
    (k, 2) int64 array
        ``(source piece, target piece)`` pairs, sorted.
    """
    from scipy.spatial import cKDTree

    surface = np.flatnonzero(marked[np.maximum(source.labels, 0)] & (source.labels >= 0))
    if not len(lone) or not len(surface):
        return np.zeros((0, 2), np.int64)
    _, size = piece_shapes(V_target, F_target, target.of_triangle, target.count)
    tree = cKDTree(V_source[surface])
    out = []
    for q in np.asarray(lone).tolist():  # one query per lone piece
        at = target.vertices(q)
        d, nearest = tree.query(V_target[at])
        if np.median(d) <= PIECE_COVER * size[q]:
            owner = np.bincount(source.labels[surface[nearest]]).argmax()
            out.append((int(owner), q))
    return np.array(sorted(out), np.int64).reshape(-1, 2)


def marked_pairs(source: MeshPieces, target: MeshPieces, markers: np.ndarray) -> np.ndarray:
    """``(source piece, target piece)`` pairs the markers make: every source piece with a
    marker, with every target piece one of its markers lands on. (k, 2) int64, sorted."""
    s = source.labels[markers[:, 0]]
    t = target.labels[markers[:, 1]]
    ok = (s >= 0) & (t >= 0)
    pairs = np.stack([s[ok], t[ok]], axis=1)
    return unique_pairs(pairs)


def piece_shapes(V: np.ndarray, F: np.ndarray, of_triangle: np.ndarray, count: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Each piece's area-weighted centroid (count, 3) and size (count,): the RMS distance
    of its surface from that centroid (independent of how finely it is meshed)."""
    use = of_triangle >= 0
    piece = of_triangle[use]
    A = 0.5 * np.linalg.norm(face_normals(V, F[use], unit=False), axis=1)
    C = triangle_centroids(V, F[use])
    area = np.bincount(piece, A, minlength=count)
    w = np.maximum(area, np.finfo(float).tiny)
    centre = np.stack([np.bincount(piece, A * C[:, k], minlength=count) for k in range(3)],
                      axis=1) / w[:, None]
    # The second moment of each triangle about the centre, by its corners and centroid.
    corners = V[F[use]]
    d2 = ((corners - centre[piece][:, None, :]) ** 2).sum(axis=2)
    dc = ((C - centre[piece]) ** 2).sum(axis=1)
    second = (d2.sum(axis=1) / 12.0 + 0.75 * dc) * A  # exact for a flat triangle
    size = np.sqrt(np.bincount(piece, second, minlength=count) / w)
    return centre, size


def place_costs(
    source: MeshPieces, V_source: np.ndarray, F_source: np.ndarray, gs: np.ndarray,
    target: MeshPieces, V_target: np.ndarray, F_target: np.ndarray, gt: np.ndarray, *,
    centre: tuple[np.ndarray, np.ndarray], size: tuple[np.ndarray, np.ndarray],
) -> np.ndarray:
    """How badly source pieces ``gs`` and target pieces ``gt`` fit by size and place.

    ``|log(r_s / r_t)|`` plus the pieces' mean distance apart (each vertex's distance
    to the other piece's surface, averaged both ways) over ``sqrt(r_s r_t)``,
    with sizes ``r`` (:func:`piece_shapes`). The distance tells apart pieces with
    nearly the same centroid (a lid's stacked lash strips); it is measured only where
    the centroids are within :data:`~deftransfer.settings.PIECE_MATCH_MAX_COST`
    twice over, the rest cost that centroid distance. (len(gs), len(gt)) float array.
    """
    from scipy.spatial import cKDTree

    (cs, ct), (rs, rt) = centre, size
    scale = np.sqrt(rs[gs][:, None] * rt[gt][None])
    ratio = np.abs(np.log(rs[gs][:, None] / rt[gt][None]))
    cost = np.linalg.norm(cs[gs][:, None] - ct[gt][None], axis=2) / scale + ratio
    near = cost < 2 * PIECE_MATCH_MAX_COST
    apart = np.zeros_like(cost)
    for side, (V_a, F_a, pieces_a, ga), (V_b, pieces_b, gb) in (
            (0, (V_target, F_target, target, gt), (V_source, source, gs)),
            (1, (V_source, F_source, source, gs), (V_target, target, gt))):
        # Per piece of a, one tree; the pieces of b near it ask it (one query each).
        lab_b = pieces_b.labels
        index_b = np.full(max(lab_b.max() + 1, 1), -1)
        index_b[gb] = np.arange(len(gb))
        for k, p in enumerate(ga.tolist()):
            ask = np.flatnonzero(near[:, k] if side == 0 else near[k])
            if not len(ask):
                continue
            tri = F_a[pieces_a.triangles(p)]
            j = min(4, len(tri))  # nearest centroids, then the exact closest point on each
            tree = cKDTree(triangle_centroids(V_a, tri))
            at = np.concatenate([pieces_b.vertices(q) for q in gb[ask].tolist()])
            _, cand = tree.query(V_b[at], k=j)
            cand = tri[cand.reshape(len(at), j)]  # (q, j, 3) corners
            P = np.repeat(V_b[at], j, axis=0)
            C = closest_points_on_triangles(P, *(V_a[cand[..., i].ravel()] for i in range(3)))
            d = np.linalg.norm(C - P, axis=1).reshape(len(at), j).min(axis=1)
            row = index_b[lab_b[at]]
            mean = np.bincount(row, d, minlength=len(gb)) / np.maximum(
                np.bincount(row, minlength=len(gb)), 1)
            if side == 0:
                apart[ask, k] += 0.5 * mean[ask]
            else:
                apart[k, ask] += 0.5 * mean[ask]
    return np.where(near, apart / scale + ratio, cost)


def carried_pieces(
    *, V_rest: np.ndarray, V_deformed: np.ndarray, pieces: MeshPieces, moving: np.ndarray,
    surface_vertices: np.ndarray, F: np.ndarray,
) -> tuple[np.ndarray, list[Similarity]]:
    """Unmarked pieces carried along with the marked surface around them.

    Each piece of ``moving`` gets the similarity that best maps the marked surface's
    vertices near it from ``V_rest`` to ``V_deformed`` (Umeyama): those within
    :data:`~deftransfer.settings.PIECE_CARRY_RADIUS` of the piece's sizes beyond the
    nearest one, from its centroid. So a tooth rides with the mouth around it, an
    eyeball with its socket and lids, and nothing floats.

    Parameters
    ----------
    V_rest : (n, 3) float array
        The source's reference (in the target's frame).
    V_deformed : (n, 3) float array
        The deformed source, valid on ``surface_vertices``.
    moving : (k,) int array
        The pieces to carry.
    surface_vertices : (j,) int array
        The marked surface's vertices.

    Returns
    -------
    V : (n, 3) float array
        ``V_deformed`` with the moving pieces carried.
    fits : list of Similarity
        Per moving piece, the similarity that carried it.
    """
    from scipy.spatial import cKDTree

    V = V_deformed.copy()
    centre, size = piece_shapes(V_rest, F, pieces.of_triangle, pieces.count)
    tree = cKDTree(V_rest[surface_vertices])
    fits = []
    for p in np.asarray(moving).tolist():  # one small fit per piece, not per vertex
        d0, _ = tree.query(centre[p])
        near = surface_vertices[tree.query_ball_point(centre[p],
                                                      d0 + PIECE_CARRY_RADIUS * 2 * size[p])]
        try:
            fit = fit_similarity(V_rest[near], V_deformed[near], where="the surface")
        except MarkerError:  # too few or collinear nearby: move with their mean shift
            shift = (V_deformed[near] - V_rest[near]).mean(axis=0) if len(near) else 0.0
            fit = Similarity(1.0, np.eye(3), np.zeros(3) + shift)
        fits.append(fit)
        at = pieces.vertices(p)
        V[at] = fit.apply(V_rest[at])
    return V, fits


def _rival(cost: np.ndarray, rows: np.ndarray, cols: np.ndarray, r: int, c: int) -> int:
    """The column another row was given (or an unassigned one) that row ``r`` could take
    instead of ``c`` at almost no extra cost: swapping them costs at most
    :data:`~deftransfer.settings.PIECE_TIE` more than the two pairs do (-1: none)."""
    given = np.full(cost.shape[1], -1)
    given[cols] = rows
    other = np.maximum(given, 0)
    has = given >= 0
    now = cost[r, c] + np.where(has, cost[other, np.arange(cost.shape[1])], 0.0)
    swapped = cost[r] + np.where(has, cost[other, c], 0.0)
    swapped[c] = np.inf
    ok = swapped <= now * (1 + PIECE_TIE)
    return int(np.argmin(np.where(ok, swapped, np.inf))) if ok.any() else -1


def _name_groups(source: MeshPieces, target: MeshPieces, free_s: np.ndarray,
                 free_t: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """The free pieces, ``(source pieces, target pieces, name)`` by a part name both sides
    use, then all the others together (name "")."""
    s_names = {source.names[i] for i in free_s}
    t_names = {target.names[j] for j in free_t}
    shared = sorted((s_names & t_names) - {""})
    groups = [(np.array([i for i in free_s if source.names[i] == n], np.int64),
               np.array([j for j in free_t if target.names[j] == n], np.int64), n)
              for n in shared]
    groups.append((np.array([i for i in free_s if source.names[i] not in shared], np.int64),
                   np.array([j for j in free_t if target.names[j] not in shared], np.int64),
                   ""))
    return groups


def _lone_notes(source: MeshPieces, target: MeshPieces, pairs: np.ndarray) -> list[str]:
    """A note for the source pieces, and one for the target pieces, that ``pairs`` leaves
    without a counterpart."""
    notes, s_text, t_text = [], source.labels_text, target.labels_text
    lone_s = np.setdiff1d(np.arange(source.count), pairs[:, 0])
    lone_t = np.setdiff1d(np.arange(target.count), pairs[:, 1])
    if len(lone_s):
        notes.append(f"{len(lone_s)} source part(s) have no counterpart on the target: "
                     + ", ".join(s_text[i] for i in lone_s.tolist())
                     + "; they follow the surface they sit on and pair no triangles")
    if len(lone_t):
        notes.append(f"{len(lone_t)} target part(s) have no counterpart on the source: "
                     + ", ".join(t_text[j] for j in lone_t.tolist())
                     + "; they pair no triangles and follow the surface they sit on")
    return notes


def piece_map(
    *, source: MeshPieces, target: MeshPieces, V_source: np.ndarray, F_source: np.ndarray,
    V_target: np.ndarray, F_target: np.ndarray, markers: np.ndarray,
    covered: np.ndarray | None = None,
) -> PieceMap:
    """Pair the pieces: by the markers, then by name, then by size and place.

    Parameters
    ----------
    V_source : (n_s, 3) float array
        The source with its marked pieces deformed and the others carried
        (:func:`carried_pieces`), so place compares in the target's shape.
    markers : (k, 2) int array
    covered : (j, 2) int array, optional
        ``(marked source piece, target piece)`` pairs of target pieces the marked
        surface covers (:func:`covered_pieces`), made with how "surface".

    Notes
    -----
    A marked source piece pairs with the target pieces its markers land on. The
    others pair one to one with the target pieces no marker claims: within a part
    name that both sides use, by size and place (the Hungarian assignment on the
    cost ``|c_s - c_t| / sqrt(r_s r_t) + |log(r_s / r_t)|`` of centroids ``c`` and
    sizes ``r``, :func:`piece_shapes`); pieces whose name the other side does not
    use, likewise among themselves. An assignment costing more than
    :data:`~deftransfer.settings.PIECE_MATCH_MAX_COST` is no counterpart. Both are
    relative measures, so the map does not depend on either mesh's frame or units.
    """
    from scipy.optimize import linear_sum_assignment

    s_text, t_text = source.labels_text, target.labels_text
    by_markers = marked_pairs(source, target, markers)
    covered = np.zeros((0, 2), np.int64) if covered is None else np.asarray(covered, np.int64)
    on = source.labels[markers[:, 0]]
    marked = np.zeros(source.count, bool)
    marked[on[on >= 0]] = True
    claimed = np.zeros(target.count, bool)
    claimed[by_markers[:, 1]] = True
    claimed[covered[:, 1]] = True
    cs, rs = piece_shapes(V_source, F_source, source.of_triangle, source.count)
    ct, rt = piece_shapes(V_target, F_target, target.of_triangle, target.count)
    groups = _name_groups(source, target, np.flatnonzero(~marked), np.flatnonzero(~claimed))
    pairs = [by_markers, covered]
    how = ["markers"] * len(by_markers) + ["surface"] * len(covered)
    notes = []
    for gs, gt, name in groups:
        if not len(gs) or not len(gt):
            continue
        if name and len(gs) == 1 and len(gt) == 1:
            pairs.append(np.array([[gs[0], gt[0]]]))
            how.append("name")
            continue
        cost = place_costs(source, V_source, F_source, gs, target, V_target, F_target, gt,
                           centre=(cs, ct), size=(rs, rt))
        rows, cols = linear_sum_assignment(cost)
        ties = []
        for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
            if not name and cost[r, c] > PIECE_MATCH_MAX_COST:
                continue
            pairs.append(np.array([[gs[r], gt[c]]]))
            how.append("name+place" if name else "place")
            rival = _rival(cost, rows, cols, r, c)
            if rival >= 0:
                ties.append(f"{s_text[gs[r]]} -> {t_text[gt[c]]} (or {t_text[gt[rival]]})")
        if ties:
            notes.append(f"{len(ties)} source part(s) match two target parts equally well by "
                         "size and place; chosen: " + ", ".join(ties))
    pairs_arr = np.concatenate(pairs).astype(np.int64) if pairs else np.zeros((0, 2), np.int64)
    order = np.lexsort((pairs_arr[:, 1], pairs_arr[:, 0]))
    pairs_arr = pairs_arr[order]
    how_sorted = tuple(how[i] for i in order.tolist())
    notes += _lone_notes(source, target, pairs_arr)
    return PieceMap(
        source_labels=source.labels, target_labels=target.labels,
        source_names=source.names, target_names=target.names, pairs=pairs_arr,
        how=how_sorted, marked=marked, warnings=tuple(notes),
    )

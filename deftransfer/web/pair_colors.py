"""The colours that show which regions of a correspondence match: the source coloured
by position, each target triangle by the source triangles paired with it."""

from __future__ import annotations

import numpy as np

from .figures import COLOR_RANGE, UNMATCHED_COLOR, hex_colors

__all__ = ["correspondence_colors", "correspondence_vertex_colors", "unmatched_triangles"]


def correspondence_colors(
    *, V_source_deformed: np.ndarray, F_source: np.ndarray, F_target: np.ndarray,
    pairs: np.ndarray, unmatched_color: str = UNMATCHED_COLOR,
) -> tuple[list[str], list[str], np.ndarray]:
    """Triangle colours that show which regions correspond.

    Each source triangle takes the colour of its centroid's position in the
    deformed source's bounding box (x, y, z mapped to red, green, blue, within
    ``COLOR_RANGE``); each target triangle takes the mean colour of the source
    triangles paired with it, or ``unmatched_color`` when it has no pair.

    Parameters
    ----------
    V_source_deformed : (n_s, 3) float array
        Source vertices after the last correspondence iteration.
    F_source : (m_s, 3) int array
        Source triangles.
    F_target : (m_t, 3) int array
        Target triangles (only their count is used).
    pairs : (k, 2) int array
        ``(source triangle, target triangle)`` pairs.
    unmatched_color : str
        Colour of target triangles without a pair.

    Returns
    -------
    source_colors : list of m_s str
        ``#rrggbb`` per source triangle.
    target_colors : list of m_t str
        ``#rrggbb`` per target triangle.
    unmatched : (m_t,) bool array
        True for target triangles without a pair.

    Examples
    --------
    >>> V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    >>> F = np.array([[0, 1, 2], [0, 1, 3]])
    >>> src, tgt, unmatched = correspondence_colors(
    ...     V_source_deformed=V, F_source=F, F_target=F, pairs=np.array([[1, 1]]))
    >>> tgt[1] == src[1], tgt[0], unmatched.tolist()
    (True, '#ff00ff', [True, False])
    """
    V, rgb_s, rgb_t, counts = _paired_colors(V_source_deformed, F_source, len(F_target), pairs)
    unmatched = counts == 0
    target = np.array(hex_colors(rgb_t), dtype=object)
    target[unmatched] = unmatched_color
    return hex_colors(rgb_s), target.tolist(), unmatched


def unmatched_triangles(pairs: np.ndarray, m_t: int) -> np.ndarray:
    """(m_t,) bool: True for target triangles in no ``(source, target)`` pair."""
    return np.bincount(np.asarray(pairs, np.int64).reshape(-1, 2)[:, 1], minlength=m_t) == 0


def _box(V: np.ndarray, F_source: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The corner and the sides (1 where flat) of the box of the source's centroids."""
    centroids = V[F_source].mean(axis=1)
    lo, hi = centroids.min(0), centroids.max(0)
    return lo, np.where(hi > lo, hi - lo, 1.0)


def _box_colors(t: np.ndarray) -> np.ndarray:
    """RGB of positions ``t`` in the unit box, within COLOR_RANGE."""
    return COLOR_RANGE[0] + (COLOR_RANGE[1] - COLOR_RANGE[0]) * t


def _paired_colors(V_source_deformed, F_source, m_t: int, pairs):
    """The source (as float), the RGB of every source triangle (its centroid in the
    centroids' box), the mean RGB of the source triangles paired with every target
    triangle (0 for none) and their count."""
    V = np.asarray(V_source_deformed, dtype=np.float64)
    F_source = np.asarray(F_source)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    lo, span = _box(V, F_source)
    rgb_s = _box_colors((V[F_source].mean(axis=1) - lo) / span)
    counts = np.bincount(pairs[:, 1], minlength=m_t).astype(np.float64)
    sums = np.stack([np.bincount(pairs[:, 1], weights=rgb_s[pairs[:, 0], c], minlength=m_t)
                     for c in range(3)], axis=1)
    return V, rgb_s, sums / np.maximum(counts, 1.0)[:, None], counts


def correspondence_vertex_colors(
    *, V_source_deformed: np.ndarray, F_source: np.ndarray, n_target: int,
    F_target: np.ndarray, pairs: np.ndarray, unmatched_color: str = UNMATCHED_COLOR,
) -> tuple[list[str], list[str]]:
    """The colours of :func:`correspondence_colors`, per vertex.

    plotly's hover reports the picked *triangle* of a mesh coloured per face, but
    the vertex under the cursor (the nearest corner of the front-most triangle)
    of a mesh coloured per vertex, so the correspondence page colours vertices:
    a source vertex by its position in the box of the deformed source's
    centroids (as its triangles are coloured), a target vertex by the mean colour
    of its matched triangles, or ``unmatched_color`` when any of its triangles has
    no pair (so every unmatched triangle is drawn entirely in it).

    Returns
    -------
    source_colors : list of n_s str
    target_colors : list of n_target str

    Examples
    --------
    >>> V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    >>> F = np.array([[0, 1, 2], [0, 1, 3]])
    >>> src, tgt = correspondence_vertex_colors(
    ...     V_source_deformed=V, F_source=F, n_target=4, F_target=F, pairs=np.array([[1, 1]]))
    >>> tgt[3] != '#ff00ff', tgt[0] == tgt[2] == '#ff00ff'
    (True, True)
    """
    F_target = np.asarray(F_target, np.int64)
    V, _, face, counts = _paired_colors(V_source_deformed, F_source, len(F_target), pairs)
    lo, span = _box(V, F_source)
    rgb_v = _box_colors(np.clip((V - lo) / span, 0.0, 1.0))
    matched = counts > 0
    corners = F_target[matched].ravel()
    weight = np.bincount(corners, minlength=n_target).astype(np.float64)
    sums = np.stack([np.bincount(corners, weights=np.repeat(face[matched, c], 3),
                                 minlength=n_target) for c in range(3)], axis=1)
    rgb_t = sums / np.maximum(weight, 1.0)[:, None]
    target = np.array(hex_colors(rgb_t), dtype=object)
    bad = weight == 0
    bad[F_target[~matched].ravel()] = True
    target[bad] = unmatched_color
    return hex_colors(rgb_v), target.tolist()

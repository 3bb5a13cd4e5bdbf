"""Geometry on plain arrays ``V (n, 3)`` and ``F (m, 3)``; no files, no solves.

Everything here is vectorised over triangles or vertices. It is the one home of
normals (:func:`face_normals`, :func:`vertex_normals`): the file writers in
:mod:`deftransfer.io` use them too, so SciPy is imported only by the functions
that build sparse matrices (``deftransfer.io`` loads without it).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .settings import DEGENERATE_AREA

if TYPE_CHECKING:  # pragma: no cover
    import scipy.sparse as sp

    from .mesh import Mesh


def bbox_diagonal(V: np.ndarray) -> float:
    """Length of the diagonal of the axis-aligned bounding box of ``V``.

    Examples
    --------
    >>> bbox_diagonal(np.array([[0.0, 0, 0], [3, 4, 0]]))
    5.0
    """
    V = np.asarray(V, np.float64)
    return float(np.linalg.norm(V.max(axis=0) - V.min(axis=0))) if len(V) else 0.0


def lengths(D: np.ndarray) -> np.ndarray:
    """The lengths of 3-vectors ``D`` (..., 3): (...,), bit for bit
    ``np.linalg.norm(D, axis=-1)`` (the same squares summed in the same order), in a third
    of its time on a pose's vertices (a reduction over a last axis of three is slow).

    Examples
    --------
    >>> lengths(np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 2.0]])).tolist()
    [5.0, 2.0]
    """
    D = np.asarray(D, np.float64)
    x, y, z = D[..., 0], D[..., 1], D[..., 2]
    return np.sqrt(x * x + y * y + z * z)


def surface_size(V: np.ndarray, F: np.ndarray) -> float:
    """A length for the surface's size that does not depend on its frame: ``4.5 r``.

    ``r`` is the area-weighted RMS distance of the surface (the triangles ``F``)
    from its centroid, so the size is unchanged by rotations and moves, scales
    with the mesh, and does not depend on how densely it is meshed. The factor
    keeps it near the axis-aligned bounding box's diagonal for characters (lion
    1.01, cat 1.00, dog 1.00, horse 1.08, camel 1.15, ICT face 1.14 times it), so
    the default weights and cut-offs, chosen with that diagonal, keep their
    meaning. Every tolerance or weight relative to "the target's size" uses it.

    Examples
    --------
    >>> V = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    >>> round(surface_size(V, np.array([[0, 1, 2], [0, 2, 3]])), 12)  # the unit square
    1.837117307087
    """
    V = np.asarray(V, np.float64)
    # (The corners summed as a + b + c: what P.sum(axis=1) adds, in its order, to the
    # bit, without its strided reduction; 2.5 times faster on the camel.)
    P = V[F]
    a, b, c = P[:, 0], P[:, 1], P[:, 2]
    area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    if not area.sum() > 0:
        return bbox_diagonal(V)
    # The second moment of each triangle about the centroid, exactly: for a triangle
    # with corners p_k, the mean of |x|^2 over its area is (|sum p|^2 + sum |p|^2) / 12.
    mu = (area[:, None] * ((a + b + c) / 3)).sum(axis=0) / area.sum()
    P = P - mu
    a, b, c = P[:, 0], P[:, 1], P[:, 2]
    second = (((a + b + c) ** 2).sum(axis=1) + (P**2).sum(axis=(1, 2))) / 12.0
    return float(4.5 * np.sqrt((area * second).sum() / area.sum()))


def face_normals(V: np.ndarray, F: np.ndarray, *, unit: bool = True) -> np.ndarray:
    """Normals of the triangles ``F``: (m, 3), unit length (zero for degenerate ones).

    With ``unit=False`` the cross products ``(b - a) x (c - a)`` (length = twice the area).

    Examples
    --------
    >>> face_normals(np.eye(3), np.array([[0, 1, 2]]), unit=False).tolist()
    [[1.0, 1.0, 1.0]]
    """
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    n = np.cross(b - a, c - a)
    if not unit:
        return n
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def triangle_centroids(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Centroids of the triangles ``F``: (m, 3)."""
    return V[F].mean(axis=1)


def vertex_normals(
    V: np.ndarray,
    F: np.ndarray,
    *,
    unit: bool = True,
    polygon_sizes: np.ndarray | None = None,
    polygon_of_triangle: np.ndarray | None = None,
    corner_vertex: np.ndarray | None = None,
    n: int | None = None,
) -> np.ndarray:
    """Area-weighted vertex normals: (n, 3), unit length (zero where no face adds one).

    Every vertex gets the sum of the cross products ``(b - a) x (c - a)`` of its
    triangles (:func:`face_normals` with ``unit=False``: each unit normal times twice
    the triangle's area), normalised.

    The optional arrays give the normals of a polygon file's normal records (the
    ``vn`` lines of an OBJ file, one per vertex for smooth shading, one per face for
    flat shading, split at hard edges): the triangles ``F`` were fanned from
    polygons of ``polygon_sizes`` corners, a polygon's normal is the sum of its
    triangles', and every polygon corner adds its polygon's normal to the record
    ``corner_vertex`` names. So hard edges stay hard and flat faces flat.

    Parameters
    ----------
    V : (n_V, 3) float array
    F : (m, 3) int array
    unit : bool
        False: the sums, not normalised.
    polygon_sizes : (p,) int array, optional
        Corner count of every polygon, in order; default: each triangle is one.
    polygon_of_triangle : (m,) int array, optional
        The polygon every triangle was fanned from (with ``polygon_sizes``).
    corner_vertex : (c,) int array, optional
        The output row every polygon corner adds to, corners in polygon order
        (``c = polygon_sizes.sum()``), -1 for none; default ``F.ravel()``.
    n : int, optional
        Number of outputs; default ``len(V)``.

    Returns
    -------
    (n, 3) float64 array

    Raises
    ------
    ValueError
        ``polygon_sizes`` without ``polygon_of_triangle`` and ``corner_vertex``.

    Examples
    --------
    A unit square as two triangles, and as one quad whose corners share a record:

    >>> V = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    >>> F = np.array([[0, 1, 2], [0, 2, 3]])
    >>> vertex_normals(V, F)[:, 2].tolist()
    [1.0, 1.0, 1.0, 1.0]
    >>> vertex_normals(V, F, unit=False, polygon_sizes=np.array([4]),
    ...                polygon_of_triangle=np.array([0, 0]),
    ...                corner_vertex=np.array([0, 0, 0, 0]), n=1).tolist()
    [[0.0, 0.0, 8.0]]
    """
    N = face_normals(V, F, unit=False)
    if polygon_sizes is None:
        corner_face = np.repeat(np.arange(len(F)), 3)
    else:
        if polygon_of_triangle is None or corner_vertex is None:
            raise ValueError("polygon_sizes needs polygon_of_triangle and corner_vertex")
        p = len(polygon_sizes)
        if p and polygon_sizes.max() > 3:  # else one triangle per polygon, in order
            N = np.stack(
                [np.bincount(polygon_of_triangle, N[:, d], minlength=p) for d in range(3)], 1
            )
        corner_face = np.repeat(np.arange(p), polygon_sizes)
    target = F.ravel() if corner_vertex is None else corner_vertex
    used = target >= 0
    count = len(V) if n is None else n
    if not used.any():  # (bincount would give integers)
        return np.zeros((count, 3))
    if not used.all():
        target, corner_face = target[used], corner_face[used]
    # Corners in order, one bincount per axis: the sum at each vertex runs over its
    # corners in face order (the order the written files were made with).
    W = N[corner_face]
    out = np.stack([np.bincount(target, W[:, d], minlength=count) for d in range(3)], 1)
    if not unit:
        return out
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return np.divide(out, length, out=np.zeros_like(out), where=length > 0)


def fan_corners(sizes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fan triangulation of polygons with ``sizes`` corners, in corner numbers.

    Returns the polygon of every triangle, (m,), and its three corners, (m, 3),
    numbered over all polygons' corners in file order: the polygon with k corners
    at offset o gives (o, o+j, o+j+1), j = 1..k-2.
    """
    offsets = np.r_[0, np.cumsum(sizes)[:-1]]
    n_tri = sizes - 2
    poly = np.repeat(np.arange(len(sizes)), n_tri)
    j = np.arange(int(n_tri.sum())) - np.repeat(np.r_[0, np.cumsum(n_tri)[:-1]], n_tri) + 1
    o = offsets[poly]
    return poly, np.stack([o, o + j, o + j + 1], axis=1)


def recomputed_normals(mesh: Mesh, V: np.ndarray) -> np.ndarray:
    """New normal records for vertex positions ``V``, keeping the file's normal layout
    (:attr:`~deftransfer.mesh.Mesh.polygons`).

    Each normal record gets the area-weighted sum of the normals of the polygons
    whose corners use it (:func:`~deftransfer.geometry.vertex_normals` over the
    file's corners): a smooth-shaded file (one record per vertex) gets vertex
    normals, a flat-shaded one (one record per face) face normals, and hard edges
    (split records) stay hard.
    """
    return vertex_normals(V, mesh.F, polygon_sizes=mesh.polygon_sizes,
                          polygon_of_triangle=mesh.polygon_of_triangle,
                          corner_vertex=mesh.corner_vn, n=mesh.n_normals)


def relative_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``2 * area / longest_edge**2`` of every triangle: (m,), scale-free.

    0.87 for an equilateral triangle, about the relative height for a sliver, 0
    for a degenerate one (repeated vertex indices or coincident points included).
    """
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    twice_area = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    longest2 = np.max(
        [((b - a) ** 2).sum(1), ((c - b) ** 2).sum(1), ((a - c) ** 2).sum(1)], axis=0
    )
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(longest2 > 0, twice_area / longest2, 0.0)
    return np.where(repeated | ~np.isfinite(r), 0.0, r)


def degenerate_triangles(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Mask (m,) of triangles too flat to have a usable frame.

    ``relative_areas(V, F) < DEGENERATE_AREA``. Such triangles (paper Sec. 3: ``V``
    is singular or nearly so) are left out of every energy.
    """
    return relative_areas(V, F) < DEGENERATE_AREA


def frame_columns(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """The columns ``b - a``, ``c - a``, ``d - a`` of every triangle's frame, for one pose
    or many at once: (m, 3, 3, ...).

    ``d = a + n / sqrt(|n|)`` with ``n = (b - a) x (c - a)`` (paper Eq. 1; the
    square root makes the frame scale like its edges, so a similarity map gives
    deformation gradients equal to it); ``d - a`` is zero for a degenerate triangle.

    Parameters
    ----------
    V : (n, 3, ...) float array
        Vertex positions: ``(n, 3)`` for one pose, ``(n, 3, P)`` for P poses of one mesh
        (a vertex's poses side by side, so each triangle's columns are gathered at once
        and every coordinate is a contiguous run of poses).
    F : (m, 3) int array

    Returns
    -------
    (m, 3, 3, ...) float array
        ``E[i, j, c]`` is coordinate ``c`` of column ``j`` of triangle ``i``'s frame.

    Notes
    -----
    Every pose's columns come from the same element-wise operations, in the same order
    as for that pose alone (the cross product as :func:`numpy.cross` computes it, its
    length as :func:`numpy.linalg.norm`), so they do not depend on the poses beside it.

    Examples
    --------
    >>> E = frame_columns(np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0]]), np.array([[0, 1, 2]]))
    >>> E[0].tolist()
    [[2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 2.0]]
    """
    V = np.asarray(V, np.float64)
    a = V[F[:, 0]]
    E = np.empty((len(F), 3) + V.shape[1:])
    e1, e2, n = E[:, 0], E[:, 1], E[:, 2]
    np.subtract(V[F[:, 1]], a, out=e1)
    np.subtract(V[F[:, 2]], a, out=e2)
    product = np.empty_like(a[:, 0])
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        np.multiply(e1[:, j], e2[:, k], out=n[:, i])
        n[:, i] -= np.multiply(e1[:, k], e2[:, j], out=product)
    length = np.sqrt(np.sqrt((n * n).sum(axis=1, keepdims=True)))
    flat = ~(length > 0)
    if flat.any():
        length[flat] = 1.0
        np.copyto(n, 0.0, where=flat)
    n /= length
    return E


def triangle_frames(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Frames ``[b - a, c - a, d - a]`` as columns: (m, 3, 3) (:func:`frame_columns`).

    ``d = a + n / sqrt(|n|)`` with ``n = (b - a) x (c - a)`` (paper Eq. 1; the
    square root makes the frame scale like its edges, so a similarity map gives
    deformation gradients equal to it).
    """
    return np.ascontiguousarray(frame_columns(V, F).transpose(0, 2, 1))


def frame_inverses(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Inverses of :func:`triangle_frames`: (m, 3, 3); identity for degenerate triangles.

    Callers leave degenerate triangles (:func:`degenerate_triangles`) out; the
    identity only keeps the arrays finite.
    """
    frames = triangle_frames(V, F)
    bad = degenerate_triangles(V, F)
    frames[bad] = np.eye(3)
    # Closed form (rows of the inverse are the columns' pairwise cross products over
    # the determinant): four times faster than np.linalg.inv on stacks of 3x3.
    a, b, c = frames[:, :, 0], frames[:, :, 1], frames[:, :, 2]
    rows = np.stack([np.cross(b, c), np.cross(c, a), np.cross(a, b)], axis=1)
    det = np.einsum("ij,ij->i", a, rows[:, 0])
    return rows / det[:, None, None]


def deformation_gradients(
    V_deformed: np.ndarray, F: np.ndarray, inverse_frames: np.ndarray
) -> np.ndarray:
    """Per-triangle deformation gradients ``T_i = Ṽ_i V_i^-1`` (paper Eq. 3): (m, 3, 3).

    Parameters
    ----------
    V_deformed : (n, 3) float array
        Deformed vertex positions.
    F : (m, 3) int array
    inverse_frames : (m, 3, 3) float array
        ``frame_inverses(V_reference, F)``.
    """
    return np.matmul(triangle_frames(V_deformed, F), inverse_frames)


#: Up to this many triangles on one edge, every pair of them is adjacent; an edge
#: with more (a polygon fan over repeated vertices, a degenerate file) chains them
#: in order instead, so adjacency stays linear in the number of triangles.
MAX_EDGE_FAN = 8


def triangle_adjacency(F: np.ndarray) -> np.ndarray:
    """Pairs ``(i, j)``, ``i < j``, of triangles sharing an edge: (k, 2) int array.

    At a non-manifold edge every pair of its triangles is listed once (up to
    :data:`MAX_EDGE_FAN` triangles on the edge; beyond that each is paired with the
    next, which keeps them connected at linear cost); two triangles sharing several
    edges (e.g. a face duplicated with the opposite orientation) are listed once.
    """
    m = len(F)
    if m == 0:
        return np.zeros((0, 2), np.int64)
    edges = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    edges.sort(axis=1)
    tri = np.tile(np.arange(m), 3)
    key = edges[:, 0].astype(np.int64) * (int(F.max()) + 1) + edges[:, 1]
    order = np.argsort(key, kind="stable")
    key, tri = key[order], tri[order]
    # An edge shared by k triangles appears k times in a row; pair entries d apart.
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    run = np.diff(np.r_[starts, len(key)])
    small = np.repeat(run <= MAX_EDGE_FAN, run)
    pairs = []
    for d in range(1, min(MAX_EDGE_FAN, len(key))):
        same = key[d:] == key[:-d]
        if d > 1:
            same &= small[d:]
        if not same.any():
            break
        pairs.append(np.stack([tri[:-d][same], tri[d:][same]], axis=1))
    if not pairs:
        return np.zeros((0, 2), np.int64)
    P = np.concatenate(pairs)
    P.sort(axis=1)
    P = P[P[:, 0] != P[:, 1]]
    return unique_pairs(P)


def unique_pairs(P: np.ndarray) -> np.ndarray:
    """The distinct rows of ``P`` ((k, 2) non-negative ints), sorted: ``np.unique(P,
    axis=0)`` through a unique of one int64 key per row, 4-10x faster (the template's
    240k edges: 0.16 -> 0.045 s).

    >>> unique_pairs(np.array([[2, 0], [0, 1], [2, 0]])).tolist()
    [[0, 1], [2, 0]]
    """
    P = np.asarray(P, np.int64).reshape(-1, 2)
    if not len(P):
        return P
    m = int(P[:, 1].max()) + 1
    key = np.unique(P[:, 0] * np.int64(m) + P[:, 1])
    return np.stack([key // m, key % m], axis=1)


def vertex_components(n: int, F: np.ndarray) -> tuple[int, np.ndarray]:
    """Connected components of the vertices through the triangles ``F``.

    Returns
    -------
    count : int
    labels : (n,) int array
        Component of every vertex; vertices in no triangle get their own.
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    if len(F) == 0:
        return n, np.arange(n)
    rows = np.concatenate([F[:, 0], F[:, 1]])
    cols = np.concatenate([F[:, 1], F[:, 2]])
    A = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    return connected_components(A, directed=False)


def vertex_adjacency(n: int, F: np.ndarray) -> sp.csr_matrix:
    """Symmetric 0/1 vertex adjacency (n, n) through the edges of ``F``."""
    import scipy.sparse as sp

    rows = np.concatenate([F[:, 0], F[:, 1], F[:, 2]])
    cols = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    A = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)).tocsr()
    A = ((A + A.T) > 0).astype(np.float64)
    A.setdiag(0)
    A.eliminate_zeros()
    return A


def closest_points_on_triangles(
    P: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray
) -> np.ndarray:
    """Closest point to ``P[k]`` on triangle ``(A[k], B[k], C[k])``, for every k: (k, 3).

    The Voronoi-region test of Ericson, Real-Time Collision Detection, Sec. 5.1.5,
    evaluated for all rows at once. Degenerate triangles give one of their points.
    """
    ab, ac, ap = B - A, C - A, P - A
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = P - B
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = P - C
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        denom = va + vb + vc
        v = vb / denom
        w = vc / denom
    regions = [
        (d1 <= 0) & (d2 <= 0),
        (d3 >= 0) & (d4 <= d3),
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),
        (d6 >= 0) & (d5 <= d6),
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),
        (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
    ]
    region = np.select(regions, np.arange(6), 6)
    out = A + ab * np.where(region == 6, v, 0)[:, None] + ac * np.where(region == 6, w, 0)[:, None]
    out[region == 0] = A[region == 0]
    out[region == 1] = B[region == 1]
    out[region == 3] = C[region == 3]
    r = region == 2
    out[r] = A[r] + ab[r] * t_ab[r, None]
    r = region == 4
    out[r] = A[r] + ac[r] * t_ac[r, None]
    r = region == 5
    out[r] = B[r] + (C[r] - B[r]) * t_bc[r, None]
    bad = ~np.isfinite(out).all(axis=1)
    out[bad] = A[bad]
    return out

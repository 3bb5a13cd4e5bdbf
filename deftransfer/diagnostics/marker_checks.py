"""The checks before the correspondence, on the markers and the rest meshes only: a
target vertex used twice, a part with too few markers, and the mistakes the rest-pose
similarity fit of the markers recognises (1-based indices, swapped columns, outliers,
left and right mixed up). See :mod:`deftransfer.diagnostics`."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from ..geometry import surface_size, vertex_components
from ..settings import (
    ALTERNATIVE_FIT_RATIO,
    ALTERNATIVE_FIT_SPREAD,
    MIN_CHECKED_PAIRS,
    MIN_PART_MARKERS,
    MIRROR_AGREE,
    MIRROR_PLANE_ANGLE,
    MIRROR_SIDE,
    OUTLIER_MAD,
    OUTLIER_RATIO,
    OUTLIER_RATIO_SPREAD,
)
from ..similarity import COLLINEAR, Similarity, fit_similarity, similarity_residuals
from .findings import Finding

#: The command that shows a marker file on both meshes, which the messages suggest.
REVIEW_COMMAND = "deftransfer markers SOURCE TARGET --markers FILE"

if TYPE_CHECKING:
    from ..symmetry import Symmetry


@dataclasses.dataclass(frozen=True, eq=False)
class MarkerFit:
    """The markers' rest-pose similarity fit, made robust to a few wrong pairs.

    Attributes
    ----------
    residuals : (k,) float array
        Distance of each target marker from where the fit puts its source marker,
        as a fraction of the target's size.
    inliers : (k,) bool array
        The pairs the final fit was made from (the others are outliers).
    typical : float
        The inliers' median residual (fraction of the target's size).
    outliers : (j,) int array
        Indices of the outlier pairs, worst first.
    similarity : Similarity
        The fit, made from the inliers.
    bound : float
        The residual beyond which a pair is an outlier (fraction of the target's size).
    size : float
        The target's size (the unit of the residuals).
    """

    residuals: np.ndarray
    inliers: np.ndarray
    typical: float
    outliers: np.ndarray
    similarity: Similarity
    bound: float
    size: float

    def worst(self, count: int = 5) -> np.ndarray:
        """Indices of the ``count`` pairs with the largest residuals, worst first."""
        return np.argsort(-self.residuals, kind="stable")[:count]


def _fits(P: np.ndarray) -> bool:
    """Whether a similarity can be fitted to these points (3 or more, not on a line)."""
    if len(P) < 3:
        return False
    sv = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    return bool(sv[0] > 0 and sv[1] >= COLLINEAR * sv[0])


def marker_fit(*, V_source: np.ndarray, V_target: np.ndarray, markers: np.ndarray,
               size: float) -> MarkerFit | None:
    """The rest-pose fit of the markers and each pair's residual (None if it cannot be fitted).

    A least-squares fit is pulled towards wrong pairs, so the fit is made again
    from the pairs within ``median + OUTLIER_MAD * MAD`` of the first (twice).
    A pair is an outlier when its residual is beyond that bound and more than
    ``OUTLIER_RATIO + OUTLIER_RATIO_SPREAD / k`` times the inliers' median (k pairs:
    the median of few residuals scatters widely, so a small file needs a wider margin;
    scripts/outlier_rates.py measures it).
    """
    M = np.asarray(markers, np.int64).reshape(-1, 2)
    P, Q = V_source[M[:, 0]], V_target[M[:, 1]]
    if not (_fits(P) and _fits(Q)):
        return None
    ratio = OUTLIER_RATIO + OUTLIER_RATIO_SPREAD / len(M)
    inliers = np.ones(len(M), bool)
    for _ in range(4):
        fit = fit_similarity(P[inliers], Q[inliers])
        r = similarity_residuals(fit, P, Q) / size
        median = float(np.median(r[inliers]))
        mad = 1.4826 * float(np.median(np.abs(r[inliers] - median)))
        bound = max(median + OUTLIER_MAD * mad, ratio * median)
        new = r <= bound
        if np.array_equal(new, inliers) or not (_fits(P[new]) and _fits(Q[new])):
            break
        inliers = new
    outliers = np.flatnonzero(r > bound)
    inliers = r <= bound
    return MarkerFit(residuals=r, inliers=inliers, typical=median,
                     outliers=outliers[np.argsort(-r[outliers], kind="stable")],
                     similarity=fit, bound=bound, size=size)


@dataclasses.dataclass(frozen=True, eq=False)
class LeftRight:
    """Marker pairs whose ends lie on opposite sides of the meshes' mirror planes.

    Attributes
    ----------
    pairs : (j,) int array
        Indices of the mixed-up pairs.
    mirror : (j,) int array
        The target vertex mirroring each one's target vertex.
    residuals : (j,) float array
        Its residual: distance from where the fit puts the source vertex (fraction
        of the target's size).
    """

    pairs: np.ndarray
    mirror: np.ndarray
    residuals: np.ndarray


def left_right_mixups(
    *,
    V_source: np.ndarray,
    F_source: np.ndarray,
    V_target: np.ndarray,
    markers: np.ndarray,
    fit: MarkerFit,
    symmetry_source: Symmetry | None,
    symmetry_target: Symmetry | None,
) -> LeftRight:
    """The pairs with left and right mixed up, given both meshes' mirror planes.

    The source plane's normal mapped by the fit's rotation must lie within
    ``MIRROR_PLANE_ANGLE`` degrees of the target's (up to sign), and orients it.
    A pair is mixed up when its ends lie on opposite sides, each farther from
    its plane than ``MIRROR_SIDE`` of its mesh's size, while more than
    ``MIRROR_AGREE`` of the pairs that far from both planes lie on one side, and
    its target's mirror vertex fits: within ``fit.bound`` and better than the
    target itself.

    Parameters
    ----------
    V_source, F_source, V_target : (n_s, 3) float, (m_s, 3) int, (n_t, 3) float arrays
        The source's vertices and triangles, the target's vertices.
    markers : (k, 2) int array
    fit : MarkerFit
        The markers' fit (:func:`marker_fit`).
    symmetry_source, symmetry_target : Symmetry or None
        The meshes' planes (:func:`deftransfer.symmetry.mirror_symmetry`); nothing is
        found unless both are given.

    Returns
    -------
    LeftRight
    """
    M = np.asarray(markers, np.int64).reshape(-1, 2)
    none = LeftRight(pairs=np.zeros(0, np.int64), mirror=np.zeros(0, np.int64),
                     residuals=np.zeros(0))
    if symmetry_source is None or symmetry_target is None:
        return none
    n_s = fit.similarity.rotation @ symmetry_source.normal
    cos = float(n_s @ symmetry_target.normal)
    if abs(cos) < np.cos(np.radians(MIRROR_PLANE_ANGLE)):
        return none  # the planes do not correspond
    n_t = np.sign(cos) * symmetry_target.normal
    P, Q = V_source[M[:, 0]], V_target[M[:, 1]]
    side_s = (P - symmetry_source.point) @ symmetry_source.normal
    side_s /= surface_size(V_source, np.asarray(F_source))
    side_t = (Q - symmetry_target.point) @ n_t / fit.size
    clear = (np.abs(side_s) > MIRROR_SIDE) & (np.abs(side_t) > MIRROR_SIDE)
    crossed = clear & (np.sign(side_s) != np.sign(side_t))
    if not (clear & ~crossed).sum() > MIRROR_AGREE * clear.sum():
        return none
    ks = np.flatnonzero(crossed)
    mirror = symmetry_target.mirror[M[ks, 1]]
    r = similarity_residuals(fit.similarity, P[ks], V_target[mirror]) / fit.size
    fits = (r <= fit.bound) & (r < fit.residuals[ks])
    return LeftRight(pairs=ks[fits], mirror=mirror[fits], residuals=r[fits])


def _rms_residual(V_source: np.ndarray, V_target: np.ndarray, M: np.ndarray) -> float:
    P, Q = V_source[M[:, 0]], V_target[M[:, 1]]
    if not (_fits(P) and _fits(Q)):
        return np.inf
    return float(np.sqrt(np.mean(similarity_residuals(fit_similarity(P, Q), P, Q) ** 2)))


def _pairs_text(M: np.ndarray, ks: np.ndarray, r: np.ndarray | None = None, limit: int = 4) -> str:
    items = []
    for k in ks[:limit]:
        text = f"markers[{int(k)}] {int(M[k, 0])}:{int(M[k, 1])}"
        if r is not None:
            text += f" ({100 * r[k]:.1f} %)"
        items.append(text)
    more = f" and {len(ks) - limit} more" if len(ks) > limit else ""
    return ", ".join(items) + more


def marker_findings(
    *,
    V_source: np.ndarray,
    F_source: np.ndarray,
    V_target: np.ndarray,
    F_target: np.ndarray,
    markers: np.ndarray,
    where: str = "markers",
    symmetries: tuple[Symmetry | None, Symmetry | None] | None = None,
    review: str = REVIEW_COMMAND,
) -> list[Finding]:
    """The mistakes visible in the markers and the rest meshes alone (cheap).

    Parameters
    ----------
    V_source, F_source, V_target, F_target : (n, 3) float and (m, 3) int arrays
        The rest meshes, source and target: vertices and triangles.
    markers : (k, 2) int array
        ``(source vertex, target vertex)``, checked to be in range.
    where : str
        What the markers are (e.g. ``"markers.yml: markers"``), for messages.
    symmetries : (Symmetry or None, Symmetry or None), optional
        The source's and the target's planes of mirror symmetry
        (:func:`deftransfer.symmetry.mirror_symmetry`), when the caller has them;
        found here otherwise.
    review : str
        The command that shows the markers on both meshes, which messages suggest
        (:data:`REVIEW_COMMAND`; the template's own for ``deftransfer arkit``).

    Returns
    -------
    list of Finding
        In the order of :data:`KINDS`, then the notes (:data:`NOTES`); empty for good
        markers (of :data:`~deftransfer.settings.MIN_CHECKED_PAIRS` or more, or that
        cannot be read 1-based or swapped), and for markers the correspondence refuses
        anyway (fewer than 3, or all on one line).

    Notes
    -----
    The 1-based (or swapped) reading is named when it fits
    ``max(ALTERNATIVE_FIT_RATIO, 1 + ALTERNATIVE_FIT_SPREAD / k)`` times better than
    the file as given (RMS rest-pose residual of its ``k`` pairs), and only for
    ``k >= MIN_CHECKED_PAIRS``: the residuals of a few pairs scatter so much that
    correct files of 3 to 9 pairs (random subsets of the reference files) fit their
    shifted reading up to 50 times better, and of 10 to 15 up to 1.5 times.
    """
    V_source = np.asarray(V_source, np.float64)
    V_target = np.asarray(V_target, np.float64)
    F_source = np.asarray(F_source, np.int64)
    M = np.asarray(markers, np.int64).reshape(-1, 2)
    if not (_fits(V_source[M[:, 0]]) and _fits(V_target[M[:, 1]])):
        return []
    size = surface_size(V_target, np.asarray(F_target))
    out, notes = _reading_findings(V_source, V_target, M, size, where, review)
    out += _duplicate_target_findings(M, where)
    out += _few_marker_findings(V_source, F_source, M, where)
    if not any(f.kind in ("one-based", "swapped") for f in out):
        # (a file read the wrong way has no meaningful residuals per pair)
        out += _pair_fit_findings(V_source, F_source, V_target, M, size, where, symmetries,
                                  review)
    return out + notes


def _reading_findings(
    V_source: np.ndarray, V_target: np.ndarray, M: np.ndarray, size: float, where: str,
    review: str,
) -> tuple[list[Finding], list[Finding]]:
    """The file read 1-based or with its columns swapped, when that fits far better; or
    the note that it has too few pairs to tell."""
    out: list[Finding] = []
    notes: list[Finding] = []
    n_s, n_t = len(V_source), len(V_target)
    # The other readings of the file: 1-based (nothing is 0) and swapped (in range, and
    # not the same pairs: "i:i" markers of meshes with the same vertices).
    S = M[:, ::-1]
    one_based = bool(M.min() >= 1)
    swappable = bool(S[:, 0].max() < n_s and S[:, 1].max() < n_t and not np.array_equal(S, M))
    if (one_based or swappable) and len(M) < MIN_CHECKED_PAIRS:
        what = " or ".join(w for w, x in (("whether the indices are 1-based", one_based),
                                          ("the columns swapped", swappable)) if x)
        notes.append(Finding("unchecked", (
            f"{where}: too few pairs to check {what} ({len(M)}; the comparison needs "
            f"{MIN_CHECKED_PAIRS} or more); look at them with {review}"
        )))
        return out, notes
    if not (one_based or swappable):
        return out, notes
    as_given = _rms_residual(V_source, V_target, M)
    needed = max(ALTERNATIVE_FIT_RATIO, 1.0 + ALTERNATIVE_FIT_SPREAD / len(M))
    # 1-based: nothing is 0, and one less fits far better.
    if one_based:
        shifted = _rms_residual(V_source, V_target, M - 1)
        if shifted * needed < as_given:
            out.append(Finding("one-based", (
                f"{where}: the indices look 1-based: with 1 subtracted from each, the markers fit "
                f"{as_given / max(shifted, 1e-300):.1f} times better (rest-pose residual "
                f"{100 * as_given / size:.1f} % -> {100 * shifted / size:.1f} % of the target's "
                "size); deftransfer counts vertices from 0: subtract 1 from every index"
            )))
    # Swapped: read as target:source (when that is in range) they fit far better.
    if swappable:
        swapped = _rms_residual(V_source, V_target, S)
        if swapped * needed < as_given:
            out.append(Finding("swapped", (
                f"{where}: the source and target columns look swapped: read as target:source, "
                f"the markers fit {as_given / max(swapped, 1e-300):.1f} times better (rest-pose "
                f"residual {100 * as_given / size:.1f} % -> {100 * swapped / size:.1f} % of the "
                "target's size); a marker file gives the source vertex first"
            )))
    return out, notes


def _duplicate_target_findings(M: np.ndarray, where: str) -> list[Finding]:
    """One target vertex for several source vertices."""
    out = []
    t, first, count = np.unique(M[:, 1], return_index=True, return_counts=True)
    for v in t[count > 1][np.argsort(first[count > 1])]:
        ks = np.flatnonzero(M[:, 1] == v)
        out.append(Finding("duplicate-target", (
            f"{where}: target vertex {int(v)} is the partner of {len(ks)} source vertices "
            f"({_pairs_text(M, ks)}); pinning several source points to one target point "
            "squashes the mesh between them: check those pairs"
        )))
    return out


def _few_marker_findings(
    V_source: np.ndarray, F_source: np.ndarray, M: np.ndarray, where: str
) -> list[Finding]:
    """Source parts with too few markers to fix their size and orientation."""
    out = []
    n_s = len(V_source)
    _, labels = vertex_components(n_s, F_source)
    used = np.zeros(n_s, bool)
    used[F_source.ravel()] = True
    for part in np.unique(labels[used]):
        mine = np.flatnonzero(labels[M[:, 0]] == part)
        if len(mine) == 0:
            continue  # a part without any marker is carried by the surface around it
        vertices = np.flatnonzero((labels == part) & used)
        head = f"{where}: the source part of {len(vertices)} vertices around vertex {vertices[0]}"
        if len(mine) < MIN_PART_MARKERS or not _fits(V_source[M[mine, 0]]):
            what = (f"only {len(mine)} marker{'s' if len(mine) > 1 else ''}"
                    if len(mine) < MIN_PART_MARKERS else f"{len(mine)} markers on one line")
            out.append(Finding("few-markers", (
                f"{head} has {what}; a part needs {MIN_PART_MARKERS} or more, not on one line, "
                "to fix its size and orientation: add markers on it"
            )))
    return out


def _pair_fit_findings(
    V_source: np.ndarray, F_source: np.ndarray, V_target: np.ndarray, M: np.ndarray,
    size: float, where: str,
    symmetries: tuple[Symmetry | None, Symmetry | None] | None, review: str,
) -> list[Finding]:
    """Pairs with left and right mixed up, and pairs that do not fit the others."""
    fit = marker_fit(V_source=V_source, V_target=V_target, markers=M, size=size)
    if fit is None:
        return []
    out = []
    if symmetries is None:
        symmetries = marker_symmetries(V_source, V_target)
    mixed = left_right_mixups(V_source=V_source, F_source=F_source, V_target=V_target,
                              markers=M, fit=fit, symmetry_source=symmetries[0],
                              symmetry_target=symmetries[1])
    for k, j, r in zip(mixed.pairs, mixed.mirror, mixed.residuals, strict=True):
        out.append(Finding("left-right", (
            f"{where}[{k}] {M[k, 0]}:{M[k, 1]}: the target is on the other side (left and "
            f"right mixed up?); its mirror vertex {j} fits ({100 * r:.1f} % of the "
            f"target's size from where the rest-pose fit puts the source vertex, instead "
            f"of {100 * fit.residuals[k]:.1f} %)"
        )))
    ks = fit.outliers[~np.isin(fit.outliers, mixed.pairs)]
    if len(ks):
        out.append(Finding("outlier", (
            f"{where}: {len(ks)} marker pair{'s do' if len(ks) > 1 else ' does'} not fit the "
            f"others: {_pairs_text(M, ks, fit.residuals)} of the target's size from where "
            f"the rest-pose fit puts {'them' if len(ks) > 1 else 'it'} (typical "
            f"{100 * fit.typical:.1f} %); check {'them' if len(ks) > 1 else 'it'} with {review}"
        )))
    return out


def marker_symmetries(
    V_source: np.ndarray, V_target: np.ndarray
) -> tuple[Symmetry | None, Symmetry | None]:
    """Both meshes' planes of mirror symmetry (the target's only if the source has one)."""
    from ..symmetry import SYMMETRY_TOLERANCE, mirror_symmetry  # here: scipy.spatial

    # The first candidate plane within half the tolerance: on the reference meshes the
    # plane the full search finds, 5 to 10 times faster (0.03 s instead of 0.14 s on
    # the camel's 21887 vertices).
    good_enough = SYMMETRY_TOLERANCE / 2
    source = mirror_symmetry(V_source, good_enough=good_enough)
    if source is None:
        return None, None
    return source, mirror_symmetry(V_target, good_enough=good_enough)

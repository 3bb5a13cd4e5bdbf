"""The checks after the correspondence, on its result: target triangles without a
partner, how far the deformed source stays from the target, and whether the markers
leave much of the source far from every marker. See :mod:`deftransfer.diagnostics`."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from ..geometry import closest_points_on_triangles, surface_size, vertex_components
from ..settings import (
    COVERAGE_DISTANCE,
    COVERAGE_WARN,
    FAR_MEAN_WARN,
    FAR_P95_WARN,
    UNMATCHED_WARN,
)
from .findings import Finding

if TYPE_CHECKING:
    pass


#: Candidate triangles (nearest centroids) per point for surface distances.
_CANDIDATES = 8


def coverage_findings(
    *, V_source: np.ndarray, F_source: np.ndarray, markers: np.ndarray, where: str = "markers"
) -> list[Finding]:
    """Source parts whose markers leave much of them far from every marker.

    A part has too few markers when more than ``COVERAGE_WARN`` of its vertices are
    farther than ``COVERAGE_DISTANCE`` of its size from all of its markers. Few
    markers are enough for a simple shape, so the pipeline asks this only to name
    the cause of a poor fit (:func:`fit_findings` found something).

    Returns
    -------
    list of Finding
        Of kind ``"few-markers"``; empty when every part is covered.
    """
    V = np.asarray(V_source, np.float64)
    F = np.asarray(F_source, np.int64)
    M = np.asarray(markers, np.int64).reshape(-1, 2)
    _, labels = vertex_components(len(V), F)
    used = np.zeros(len(V), bool)
    used[F.ravel()] = True
    out = []
    from scipy.spatial import cKDTree  # here: transfer never needs it (0.12 s of import)

    for part in np.unique(labels[used]):
        mine = np.flatnonzero(labels[M[:, 0]] == part)
        if len(mine) == 0:
            continue
        vertices = np.flatnonzero((labels == part) & used)
        d, _ = cKDTree(V[M[mine, 0]]).query(V[vertices])
        d /= surface_size(V, F[labels[F[:, 0]] == part])
        bare = d > COVERAGE_DISTANCE
        if bare.mean() > COVERAGE_WARN:
            out.append(Finding("few-markers", (
                f"{where}: the source part of {len(vertices)} vertices around vertex "
                f"{vertices[0]} has too few markers ({len(mine)}): {100 * bare.mean():.0f} % of "
                f"its vertices are farther than {100 * COVERAGE_DISTANCE:g} % of its size from "
                f"every marker (the farthest is vertex {vertices[np.argmax(d)]}); add markers "
                "there"
            )))
    return out


def surface_distances(P: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Distance from each point ``P (k, 3)`` to the surface ``(V, F)``: (k,).

    The closest point among the triangles with the ``_CANDIDATES`` nearest
    centroids (exact for points near the surface, an upper bound otherwise).
    """
    P = np.asarray(P, np.float64)
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    from scipy.spatial import cKDTree

    tree = cKDTree(V[F].mean(axis=1))
    k = min(_CANDIDATES, len(F))
    _, cand = tree.query(P, k=k)
    cand = cand.reshape(len(P), k)
    A, B, C = (V[F[cand.ravel(), c]] for c in range(3))
    Q = closest_points_on_triangles(np.repeat(P, k, axis=0), A, B, C)
    d = np.linalg.norm(Q - np.repeat(P, k, axis=0), axis=1).reshape(len(P), k)
    return d.min(axis=1)


@dataclasses.dataclass(frozen=True, eq=False)
class FitReport:
    """How well the deformed source fits the target.

    Attributes
    ----------
    target_distance : (n_t,) float array
        Each target vertex's distance to the deformed source's surface (fraction of
        the target's size): the correspondence page's heat map (empty if not asked for).
    source_mean, source_p95 : float
        Mean and 95th percentile of the deformed source vertices' distance to the
        target's surface (fractions of the target's size).
    unmatched : int
        Target triangles without a source partner.
    findings : list of Finding
    """

    target_distance: np.ndarray
    source_mean: float
    source_p95: float
    unmatched: int
    findings: list[Finding]


def fit_findings(
    *,
    V_source_deformed: np.ndarray,
    F_source: np.ndarray,
    V_target: np.ndarray,
    F_target: np.ndarray,
    pairs: np.ndarray,
    where: str = "target",
    target_distance: bool = True,
) -> FitReport:
    """The correspondence's result checked: unmatched target triangles, distances.

    Parameters
    ----------
    V_source_deformed : (n_s, 3) float array
        The source after the correspondence's deformation (in the target's frame).
    F_source : (m_s, 3) int array
    V_target : (n_t, 3) float array
    F_target : (m_t, 3) int array
    pairs : (p, 2) int array
        ``(source triangle, target triangle)`` pairs.
    where : str
        What the target is (its file name), for messages.
    target_distance : bool
        Whether to measure :attr:`FitReport.target_distance` (the heat map; it is the
        larger part of the work, and is left empty when not asked for).

    Returns
    -------
    FitReport
    """
    Vd = np.asarray(V_source_deformed, np.float64)
    Vt = np.asarray(V_target, np.float64)
    Fs, Ft = np.asarray(F_source, np.int64), np.asarray(F_target, np.int64)
    size = surface_size(Vt, Ft)
    used_s = np.unique(Fs)
    d_source = surface_distances(Vd[used_s], Vt, Ft) / size
    d_target = surface_distances(Vt, Vd, Fs) / size if target_distance else np.zeros(0)
    mean, p95 = float(d_source.mean()), float(np.percentile(d_source, 95))
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    unmatched = len(Ft) - len(np.unique(pairs[:, 1]))
    out: list[Finding] = []
    if unmatched > UNMATCHED_WARN * len(Ft):
        out.append(Finding("unmatched", (
            f"{where}: {unmatched} of {len(Ft)} target triangles ({100 * unmatched / len(Ft):.1f}"
            " %) have no source partner: the deformed source does not reach them; check the "
            "markers near them (magenta on correspondence.html) or add markers there"
        )))
    if mean > FAR_MEAN_WARN or p95 > FAR_P95_WARN:
        out.append(Finding("far", (
            f"{where}: the deformed source stays far from the target: closest-point distance "
            f"mean {100 * mean:.2f} %, 95th percentile {100 * p95:.2f} % of the target's size "
            f"(good markers give under {100 * FAR_MEAN_WARN:g} % and {100 * FAR_P95_WARN:g} %); "
            "check the markers (correspondence.html colours the target by this distance)"
        )))
    return FitReport(target_distance=d_target, source_mean=mean, source_p95=p95,
                     unmatched=unmatched, findings=out)

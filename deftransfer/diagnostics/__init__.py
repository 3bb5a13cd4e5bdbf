"""Checks that catch wrong markers, on plain arrays: what to warn about, and why.

Wrong markers do not make the correspondence fail: they make it quietly bad
(1-based indices left 151 of the low-poly dog's 960 triangles without a partner,
swapped columns 243). These checks say so, one line each, with what to check.

Two groups, cheapest first:

- :func:`marker_findings`, before the correspondence, on the markers and the rest
  meshes only: a target vertex used twice, a source part with too few markers,
  and the mistakes recognised by the rest-pose similarity fit
  (:func:`deftransfer.similarity.fit_similarity`) of the markers: indices that
  look 1-based (the markers shifted by one fit far better), source and target
  columns swapped (read the other way round they fit far better), and marker
  pairs whose residual is an outlier among the others'; when both meshes have a
  plane of mirror symmetry (:func:`deftransfer.symmetry.mirror_symmetry`), pairs
  whose ends lie on opposite sides (left and right mixed up). A file of few pairs is
  not compared with its other readings (two fits of a handful of points differ
  by chance): a note (:data:`NOTES`) says so, which ``--strict`` lets pass;
- :func:`fit_findings`, after it, on its result: target triangles without a
  partner, and how far the deformed source stays from the target; when it finds
  something, :func:`coverage_findings` says whether the markers leave much of
  the source far from every marker (too few markers for a part).

Distances are fractions of the target's size (:func:`deftransfer.geometry.surface_size`),
so no threshold depends on units. The thresholds are in :mod:`deftransfer.settings`.
"""

from .findings import KINDS, NOTES, Finding, out_of_range_hint, strict_error
from .fit_checks import FitReport, coverage_findings, fit_findings, surface_distances
from .marker_checks import (
    LeftRight,
    MarkerFit,
    left_right_mixups,
    marker_findings,
    marker_fit,
    marker_symmetries,
)

__all__ = ["KINDS", "NOTES", "Finding", "FitReport", "LeftRight", "MarkerFit",
           "coverage_findings", "fit_findings", "left_right_mixups", "marker_findings",
           "marker_fit", "marker_symmetries", "out_of_range_hint", "strict_error",
           "surface_distances"]

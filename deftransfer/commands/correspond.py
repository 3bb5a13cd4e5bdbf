"""``deftransfer correspond``: the triangle correspondence of two meshes, on files."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from .. import diagnostics
from ..correspondence import Correspondence, correspond
from ..errors import DeftransferWarning, MarkerError
from ..geometry import surface_size
from ..io import (
    CORRESPONDENCE_NAME,
    Mesh,
    StoredCorrespondence,
    correspondence_bytes,
    read_markers,
    read_mesh,
    read_yaml_mapping,
    stored_correspondence,
)
from ..output.replace_rules import correspondence_for
from ..progress import Progress
from ..settings import Settings
from ..similarity import SNAP_NOTE_DEGREES, Similarity, rotation_text
from ..validate import checked_markers
from .pages import stage_correspondence_page
from .references import parts_read
from .report import Report, finish_interrupted, slow_factorisation_notes, timed, warn_findings
from .streaming import Within, staging


def load_settings(
    settings_file: str | os.PathLike | None = None,
    base: Settings | None = None,
    **overrides,
) -> Settings:
    """Defaults <- a YAML settings file (bare or under ``settings:``) <- flags."""
    settings = base or Settings()
    if settings_file is not None:
        obj = read_yaml_mapping(settings_file)
        obj = obj.get("settings", obj) if isinstance(obj.get("settings"), dict) else obj
        settings = Settings.from_mapping({**settings.to_dict(), **obj}, str(settings_file))
    return settings.replace(**overrides)


def run_correspond(  # 10 parameters: the three inputs, where, how, and two callers' seams
    source_path: str | os.PathLike | Mesh,
    target_path: str | os.PathLike | Mesh,
    markers: str | os.PathLike | np.ndarray,
    *,
    out_dir: str | os.PathLike,
    settings: Settings | None = None,
    html: bool = True,
    quiet: bool = True,
    markers_name: str | None = None,
    strict: bool = False,
    within: Within | None = None,
) -> tuple[Report, StoredCorrespondence]:
    """``deftransfer correspond``: write ``out_dir/correspondence.npz`` (and its page).

    The meshes are OBJ files or meshes already read (a mesh from arrays, e.g. the
    Blender add-on's, corresponds as the same OBJ would); ``markers_name`` is what
    messages call markers given as an array; ``within.stage``: see :class:`Within`.
    The marker checks (:mod:`deftransfer.diagnostics`) warn (DeftransferWarning); with
    ``strict`` they raise a MarkerError instead and nothing is written. Their notes (too
    few pairs to check), like the rotation's, go into ``Report.notes``.
    """
    within = within or Within()
    progress, out_dir, shared = Progress(quiet), Path(out_dir), within.stage
    report = Report(out_dir=out_dir)
    if shared is None:  # else the caller, who commits, has finished the folder
        report.notes += finish_interrupted(out_dir)
    with timed(report, "load"):
        source = source_path if isinstance(source_path, Mesh) else read_mesh(source_path)
        target = target_path if isinstance(target_path, Mesh) else read_mesh(target_path)
        M, where = _input_markers(markers, markers_name, source=source, target=target)
    report.notes += parts_read(source=source, target=target)
    inputs = [("source mesh", source.path), ("target mesh", target.path),
              ("marker file", None if isinstance(markers, np.ndarray) else markers)]
    settings = settings or Settings()
    with timed(report, "checks"):
        findings = diagnostics.marker_findings(V_source=source.V, F_source=source.F,
                                               V_target=target.V, F_target=target.F, markers=M,
                                               where=where, review=within.review)
        report.notes += warn_findings(findings, strict, where)
    corr = _corresponded(source, target, M, settings, progress, report)
    piece_notes = corr.pieces.warnings if corr.pieces is not None else ()
    for message in piece_notes:
        warnings.warn(f"parts: {message}", DeftransferWarning, stacklevel=2)
    with timed(report, "checks"):
        fit, after, marker_fit = _fit_checks(corr, source=source, target=target, where=where,
                                             target_distance=html)
        report.notes += warn_findings(after, strict, where)
    report.counts.update(warnings=sum(not f.note for f in findings + after) + len(piece_notes),
                         **_correspondence_counts(corr))
    report.notes += _rotation_notes(corr.stats["rotation"], corr.similarity, where)
    report.notes += slow_factorisation_notes(corr.timings["slowest_factorisation"],
                                             corr.stats["backend"])
    stored = stored_correspondence(
        out_dir / CORRESPONDENCE_NAME, source=source, target=target, pairs=corr.pairs,
        markers=corr.markers, V_source_deformed=corr.V_source_deformed,
        settings=corr.settings.to_dict(), stats=corr.stats, similarity=corr.similarity,
        pieces=corr.pieces)
    data = correspondence_bytes(stored)
    with staging(shared, inputs, report) as stage:
        stage.add(out_dir / CORRESPONDENCE_NAME, data, replaces=correspondence_for(target.path))
        if html:
            with timed(report, "html"):
                stage_correspondence_page(stage, out_dir, stored, fit, marker_fit)
    return report, stored


def _corresponded(source: Mesh, target: Mesh, M: np.ndarray, settings: Settings,
                  progress: Progress, report: Report) -> Correspondence:
    """The correspondence, a progress step per closest-point weight; its timings go into
    ``report``."""
    with (timed(report, "correspondence"),
          progress.bar(len(settings.w_closest), "correspondence") as bar):
        corr = correspond(
            V_source=source.V, F_source=source.F, V_target=target.V, F_target=target.F,
            markers=M, settings=settings, progress=lambda done, total, msg: bar.update(),
            names=(str(source.path or "source"), str(target.path or "target")),
            parts_source=source.parts, parts_target=target.parts,
        )
    report.timings.update(corr.timings)
    return corr


def _input_markers(
    markers: str | os.PathLike | np.ndarray, markers_name: str | None, *, source: Mesh,
    target: Mesh
) -> tuple[np.ndarray, str]:
    """The markers (a marker file, or an array that messages call ``markers_name``)
    checked against both meshes, and what messages call them."""
    if isinstance(markers, np.ndarray):
        M, where = markers, markers_name or "markers"
    else:
        M, where = read_markers(markers), f"{markers}: markers"
    try:
        M = checked_markers(M, n_source=len(source.V), n_target=len(target.V), where=where)
    except MarkerError as err:
        hint = diagnostics.out_of_range_hint(M, n_source=len(source.V), n_target=len(target.V))
        if hint:
            raise MarkerError(f"{err}; {hint}") from err
        raise
    return M, where


def _fit_checks(
    corr: Correspondence, *, source: Mesh, target: Mesh, where: str, target_distance: bool
) -> tuple[diagnostics.FitReport, list[diagnostics.Finding], diagnostics.MarkerFit]:
    """How well the deformed source fits the target, what looks wrong in it (with the
    cause, if it is too few markers), and how well the markers fit a similarity."""
    fit = diagnostics.fit_findings(V_source_deformed=corr.V_source_deformed, F_source=source.F,
                                   V_target=target.V, F_target=target.F, pairs=corr.pairs,
                                   where=str(target.path or "target"),
                                   target_distance=target_distance)
    after = fit.findings
    if after:  # name the cause, if it is too few markers
        after = after + diagnostics.coverage_findings(V_source=source.V, F_source=source.F,
                                                      markers=corr.markers, where=where)
    marker_fit = diagnostics.marker_fit(V_source=source.V, V_target=target.V, markers=corr.markers,
                                        size=surface_size(target.V, target.F))
    return fit, after, marker_fit


def _correspondence_counts(corr: Correspondence) -> dict[str, float | str]:
    """What the command's summary line says of a correspondence."""
    return {
        "pairs": len(corr.pairs),
        "target_unmatched": (corr.stats["target_triangles"]
                             - corr.stats["target_triangles_matched"]),
        "target_triangles": corr.stats["target_triangles"],
        "markers": len(corr.markers),
        "similarity": corr.stats["rotation"]["summary"],
        "part_map": ("" if corr.pieces is None or len(corr.pieces.pairs) == 1
                     and len(corr.pieces.source_names) == 1
                     else corr.pieces.summary() + "\n" + "\n".join(corr.pieces.by_name())),
    }


def _rotation_notes(rotation: dict, used: Similarity, where: str) -> list[str]:
    """A line when ``rotation: auto`` snapped the markers' fit by more than a few degrees."""
    if rotation["choice"] != "axis-aligned" or rotation["moved_degrees"] <= SNAP_NOTE_DEGREES:
        return []
    fit = Similarity.from_dict(rotation["fit"])
    return [f"{where}: rotation {rotation_text(used.rotation)} is used, the axis-aligned "
            f"rotation nearest the markers' fit ({rotation_text(fit.rotation)}, "
            f"{rotation['moved_degrees']:.1f} deg away): right for characters of other "
            "proportions modelled in one frame; if the target is truly turned, keep the fit "
            "with rotation: markers (--rotation markers)"]

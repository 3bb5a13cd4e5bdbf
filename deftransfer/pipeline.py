"""The one place that chains the steps, reports progress and writes outputs.

Every command reads and checks all its inputs first, computes, then stages all
its outputs as temporary files and renames them into place together
(:mod:`deftransfer.io.commit`): a failure leaves no result behind and never
destroys an earlier one. Progress goes to :mod:`deftransfer.progress`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import filecmp
import os
import platform
import shutil
import time
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from . import __version__, diagnostics, linalg
from .correspondence import Correspondence, correspond
from .errors import (
    ConfigError,
    CorrespondenceError,
    DeftransferWarning,
    MarkerError,
    MeshError,
    PoseError,
)
from .geometry import bbox_diagonal, surface_size
from .io import (
    CORRESPONDENCE_NAME,
    DEFAULT_FPS,
    Format,
    Frames,
    Mesh,
    PoseHeader,
    Sink,
    Staging,
    StoredCorrespondence,
    correspondence_bytes,
    load_correspondence,
    mesh_from_arrays,
    opener,
    output_formats,
    pose_format,
    read_config,
    read_markers,
    read_mesh,
    read_yaml_mapping,
    reread_mesh,
    result_header,
    stored_correspondence,
    with_materials_for,
    with_mtllib_renamed,
)
from .io.commit import (
    Replaces,
    StagedFile,
    correspondence_for,
    finish_interrupted_commits,
    format_result_for,
    refuse_early,
    result_for,
)
from .io.mtl import LibraryCopy, copied_library, library_copy
from .poses import SourcePoses, evenly_spaced, read_poses, scaled_poses
from .progress import Progress
from .settings import (
    PAGE_FRAMES,
    POSE_BATCH,
    SLOW_FACTORISATION_SECONDS,
    Constraints,
    Settings,
)
from .similarity import SNAP_NOTE_DEGREES, Similarity, rest_similarity, rotation_text
from .transfer import Transfer
from .validate import checked_markers


@dataclasses.dataclass
class Report:
    """What a command did: files written, counts and timings (seconds)."""

    out_dir: Path
    files: list[Path] = dataclasses.field(default_factory=list)
    timings: dict[str, float] = dataclasses.field(default_factory=dict)
    counts: dict[str, float | str] = dataclasses.field(default_factory=dict)
    index: Path | None = None
    #: What the user should know that is no warning (``--strict`` passes): one line each.
    notes: list[str] = dataclasses.field(default_factory=list)
    #: How far the results are from reference results (``target.poses`` of a config).
    comparison: dict = dataclasses.field(default_factory=dict)


# --------------------------------------------------------------------------------------
# Settings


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


# --------------------------------------------------------------------------------------
# Commands


@contextlib.contextmanager
def _timed(report: Report, step: str) -> Iterator[None]:
    """Add the seconds the block takes to ``report.timings[step]`` (a step timed in
    parts, such as the checks before and after the correspondence, adds up)."""
    t0 = time.perf_counter()
    yield
    report.timings[step] = report.timings.get(step, 0.0) + time.perf_counter() - t0


def finish_interrupted(*folders: Path) -> list[str]:
    """Before a command reads or writes its output folders: finish the commit a killed
    run left half done in each (:func:`~deftransfer.io.commit.finish_interrupted_commits`);
    returns a note per folder where there was one. A folder given twice is looked at once."""
    notes = []
    for folder in dict.fromkeys(Path(f) for f in folders):
        done = finish_interrupted_commits(folder)
        if done:
            notes.append(f"{folder}: finished putting in place {len(done)} files of an "
                         "earlier run that was stopped while it wrote them")
    return notes


@contextlib.contextmanager
def _staging(
    shared: Staging | None, inputs: Sequence[tuple[str, str | os.PathLike | None]],
    report: Report,
) -> Iterator[Staging]:
    """Where a command stages its outputs: ``shared`` (its caller commits), or a new
    staging committed when the block ends, the files it wrote into ``report.files``.
    No output may replace one of the ``(role, path)`` ``inputs``."""
    if shared is not None:
        shared.protect(*inputs)
        yield shared
        return
    with Staging(inputs) as stage:
        yield stage
        report.files = stage.commit()


def _target_mesh(stored: StoredCorrespondence) -> Mesh:
    """The target mesh file (for its layout), checked to be the one corresponded."""
    path = Path(stored.meta.get("target_path") or "")
    if not stored.meta.get("target_path"):
        return mesh_from_arrays(stored.V_target, stored.F_target)
    try:
        target = reread_mesh(path, V=stored.V_target, F=stored.F_target,
                            sha256=stored.meta.get("target_sha256", ""), layout=stored.layout)
    except MeshError as err:
        raise CorrespondenceError(
            f"{stored.path}: cannot read its target mesh ({err}); put the target back or run "
            "deftransfer correspond again"
        ) from err
    if target is None:
        raise CorrespondenceError(
            f"{path}: the target changed since {stored.path.name} was made; run deftransfer "
            "correspond again"
        )
    return target


def _source_reference(stored: StoredCorrespondence) -> Mesh:
    mesh = mesh_from_arrays(stored.V_source, stored.F_source)
    name = Path(stored.meta.get("source_path") or "source reference")
    return dataclasses.replace(
        mesh, faces_digest=stored.meta.get("source_faces_digest", ""), path=name
    )


def _obj_header(target: Mesh, pose: str, corr_path: Path) -> str:
    return result_header(target=target.path, pose=pose, correspondence=corr_path.name,
                         version=__version__)


def run_correspond(
    source_path: str | os.PathLike | Mesh,
    target_path: str | os.PathLike | Mesh,
    markers: str | os.PathLike | np.ndarray,
    *,
    out_dir: str | os.PathLike,
    settings: Settings | None = None,
    html: bool = True,
    quiet: bool = True,
    markers_name: str | None = None,
    shared: Staging | None = None,
    strict: bool = False,
) -> tuple[Report, StoredCorrespondence]:
    """``deftransfer correspond``: write ``out_dir/correspondence.npz`` (and its page).

    The meshes are OBJ files or meshes already read (a mesh from arrays, e.g. the
    Blender add-on's, corresponds as the same OBJ would). With ``shared``, outputs are
    staged there and committed by the caller, which has finished what a killed run left
    in ``out_dir`` (:func:`finish_interrupted`). The marker checks
    (:mod:`deftransfer.diagnostics`) warn (DeftransferWarning); with ``strict`` they
    raise a MarkerError instead and nothing is written. Their notes (too few pairs to
    check), like the rotation's, go into ``Report.notes``; ``strict`` lets them pass.
    """
    progress = Progress(quiet)
    out_dir = Path(out_dir)
    report = Report(out_dir=out_dir)
    if shared is None:  # else the caller, who commits, has finished the folder
        report.notes += finish_interrupted(out_dir)
    with _timed(report, "load"):
        source = source_path if isinstance(source_path, Mesh) else read_mesh(source_path)
        target = target_path if isinstance(target_path, Mesh) else read_mesh(target_path)
        M, where = _input_markers(markers, markers_name, source=source, target=target)
    inputs = [("source mesh", source.path), ("target mesh", target.path),
              ("marker file", None if isinstance(markers, np.ndarray) else markers)]
    settings = settings or Settings()
    with _timed(report, "checks"):
        findings = diagnostics.marker_findings(V_source=source.V, F_source=source.F,
                                               V_target=target.V, F_target=target.F, markers=M,
                                               where=where)
        report.notes += _warn_findings(findings, strict, where)
    with (_timed(report, "correspondence"),
          progress.bar(len(settings.w_closest), "correspondence") as bar):
        corr = correspond(
            V_source=source.V, F_source=source.F, V_target=target.V, F_target=target.F,
            markers=M, settings=settings, progress=lambda done, total, msg: bar.update(),
            names=(str(source.path or "source"), str(target.path or "target")),
        )
    report.timings.update(corr.timings)
    with _timed(report, "checks"):
        fit, after, marker_fit = _fit_checks(corr, source=source, target=target, where=where,
                                             target_distance=html)
        report.notes += _warn_findings(after, strict, where)
    report.counts.update(warnings=sum(not f.note for f in findings + after),
                         **_correspondence_counts(corr))
    report.notes += _rotation_notes(corr.stats["rotation"], corr.similarity, where)
    report.notes += slow_factorisation_notes(corr.timings["slowest_factorisation"],
                                             corr.stats["backend"])
    stored = stored_correspondence(
        out_dir / CORRESPONDENCE_NAME, source=source, target=target, pairs=corr.pairs,
        markers=corr.markers, V_source_deformed=corr.V_source_deformed,
        settings=corr.settings.to_dict(), stats=corr.stats, similarity=corr.similarity,
    )
    data = correspondence_bytes(stored)
    with _staging(shared, inputs, report) as stage:
        stage.add(out_dir / CORRESPONDENCE_NAME, data, replaces=correspondence_for(target.path))
        if html:
            with _timed(report, "html"):
                _stage_correspondence_page(stage, out_dir, stored, fit, marker_fit)
    return report, stored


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


_FAST_HINT = 'pip install "deftransfer[fast]"'


_PARDISO_HINT = 'pip install "deftransfer[pardiso]"'


def slow_factorisation_notes(seconds: float, backend: str) -> list[str]:
    """The one line that says how to factorise faster: SuperLU took more than
    :data:`~deftransfer.settings.SLOW_FACTORISATION_SECONDS` and cvxopt is not installed.
    It names the ``pardiso`` extra too where MKL has wheels (x86-64 Linux and Windows) and
    it is missing."""
    if (backend not in ("splu", "splu-metis")
            or seconds <= SLOW_FACTORISATION_SECONDS
            or linalg.backend_available("cvxopt")):
        return []
    pardiso = ""
    if (platform.machine().lower() in ("x86_64", "amd64") and platform.system() != "Darwin"
            and not linalg.backend_available("pardiso")):
        pardiso = (f"; or {_PARDISO_HINT}, MKL's PARDISO, 4x faster to refactorise (not GPL: "
                   "Intel's licences)")
    return [f"the factorisation took {seconds:.1f} s with SciPy's SuperLU ({backend}); "
            f"{_FAST_HINT} adds cvxopt's CHOLMOD, 4-5x faster on large meshes (cvxopt is "
            f"GPL-3 licensed){pardiso} (README, Licenses and data)"]


def _warn_findings(findings: list[diagnostics.Finding], strict: bool, where: str) -> list[str]:
    """Each finding that is a mistake as a DeftransferWarning, then, with ``strict``, an
    error; the notes (not mistakes: ``--strict`` passes) are returned, for ``Report.notes``."""
    problems = [f for f in findings if not f.note]
    for finding in problems:
        warnings.warn(finding.message, DeftransferWarning, stacklevel=3)
    if strict and problems:
        raise diagnostics.strict_error(problems, where)
    return [f.message for f in findings if f.note]


def run_markers(
    source_path: str | os.PathLike,
    target_path: str | os.PathLike,
    markers: str | os.PathLike | None = None,
    *,
    out_dir: str | os.PathLike,
) -> Report:
    """``deftransfer markers``: write ``out_dir/markers.html``, the marker web.

    With ``markers`` (a marker file in any accepted format) the page starts from
    its pairs. The mirror helper is offered when both meshes have a plane of
    mirror symmetry.
    """
    from . import web
    from .symmetry import mirror_symmetry

    out_dir = Path(out_dir)
    report = Report(out_dir=out_dir)
    report.notes += finish_interrupted(out_dir)
    t0 = time.perf_counter()
    source, target = read_mesh(source_path), read_mesh(target_path)
    M = None
    if markers is not None:
        M = checked_markers(read_markers(markers), n_source=len(source.V),
                            n_target=len(target.V), where=f"{markers}: markers")
    report.timings["load"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    sym_s, sym_t = mirror_symmetry(source.V), mirror_symmetry(target.V)
    report.timings["symmetry"] = time.perf_counter() - t0
    # A file to fix: say what looks wrong in it, here and on the page.
    findings = [] if M is None else diagnostics.marker_findings(
        V_source=source.V, F_source=source.F, V_target=target.V, F_target=target.F, markers=M,
        where=f"{markers}: markers", symmetries=(sym_s, sym_t))
    report.notes += _warn_findings(findings, False, "")
    report.counts.update(markers=0 if M is None else len(M),
                         mirror=bool(sym_s is not None and sym_t is not None))
    dest = Path(os.path.abspath(markers)) if markers is not None else (
        Path(os.path.abspath(out_dir)) / "markers.yml")
    hint = (f"Save downloads markers.yml to your browser's downloads folder: move it to "
            f"{dest}{' (replacing the file you loaded, if you mean to)' if markers else ''}, "
            f"then run: deftransfer correspond {source_path} {target_path} {dest}")
    t0 = time.perf_counter()
    html = web.markers_html(
        V_source=source.V, F_source=source.F, V_target=target.V, F_target=target.F,
        markers=M, mirror_source=None if sym_s is None or sym_t is None else sym_s.mirror,
        mirror_target=None if sym_s is None or sym_t is None else sym_t.mirror,
        source_name=Path(source_path).name, target_name=Path(target_path).name,
        save_hint=hint, warnings=[f.message for f in findings if not f.note],
        frame=_picker_frame(source, target, M),
    )
    with Staging() as stage:
        stage.add(out_dir / "plotly.min.js", None, writer=web.write_plotly_js,
                  replaces=web.is_plotly_js)
        stage.add(out_dir / "markers.html", html.encode())
        report.files = stage.commit()
    report.timings["html"] = time.perf_counter() - t0
    report.index = out_dir / "markers.html"
    return report


def _picker_frame(source: Mesh, target: Mesh, markers: np.ndarray | None) -> np.ndarray | None:
    """The rotation the marker page draws the target turned back by, as the other pages
    do: the rest-pose similarity's (``rotation: auto``) fitted to the loaded markers. None
    without markers, or with markers that fix no rotation (the page is where they are
    fixed)."""
    if markers is None or len(markers) < 3:
        return None
    try:
        rest = rest_similarity(source.V[markers[:, 0]], target.V[markers[:, 1]])
    except MarkerError:
        return None
    return rest.similarity.rotation


def run_transfer(
    poses: Sequence[str | os.PathLike],
    *,
    out_dir: str | os.PathLike,
    correspondence: str | os.PathLike | StoredCorrespondence | None = None,
    pose_scale: float | str | None = None,
    solver: str | None = None,
    html: bool = True,
    quiet: bool = True,
    shared: Staging | None = None,
    pose_arrays: SourcePoses | None = None,
    constraints: Constraints | None = None,
    formats: str | Sequence[str] | None = None,
    fps: float | None = None,
    shapes: bool = False,
    pair_weight: str | None = None,
    name: str | None = None,
    keep_results: bool = True,
    batch: int = POSE_BATCH,
    compare_with: Sequence[Path] = (),
    link_materials: bool = False,
) -> tuple[Report, np.ndarray | None]:
    """``deftransfer transfer``: write ``out_dir/<pose>.obj`` for every pose (and pages).

    ``formats`` names the result formats (default OBJ; see
    :func:`deftransfer.io.output_formats`): ``glb``, ``pc2``, ``mdd`` and ``npz``
    write one file, named after the target, for all poses. The poses are frames
    of a sequence played at ``fps`` (default 30), or with ``shapes`` independent
    shapes (blendshapes: no animation, and a page with a weight slider per shape).
    With ``shared``, outputs are staged there and committed by the caller, which has
    finished what a killed run left in the folders (:func:`finish_interrupted`);
    ``pose_arrays`` are the poses already read (and checked) by the caller;
    ``fps``, the poses' frame rate when known, is the animation page's speed.
    ``solver`` and ``pair_weight`` override the correspondence's settings (neither
    changes the pairs: the one the factorisation, the other the transfer's matrix).
    Without ``poses``, a glb source reference's morph targets (shape keys) are the
    poses, as shapes (``shapes`` on).
    With ``name``, the results are one clip among several in ``out_dir`` (the layout
    of ``deftransfer batch``): the one-file formats are written as
    ``out_dir/<name>.<suffix>`` and the OBJs into ``out_dir/<name>/``; such a run
    makes no pages (``html`` must be False).

    The poses are read, transferred and written ``batch`` at a time (into the staged
    files), so memory does not grow with their number; the results are also returned,
    as a (P, n, 3) array, with ``keep_results`` (else None). The pages show at most
    :data:`~deftransfer.settings.PAGE_FRAMES` poses. ``compare_with``, reference
    results, one per pose, gives ``report.comparison``.

    OBJ results written into another folder than their target's get a copy of its
    material libraries and the textures they name (a results folder that travels);
    with ``link_materials`` they name the target's own by a relative path instead.
    """
    if name is not None and html:
        raise ValueError("run_transfer: the pages are made for a folder of one result; "
                         "pass html=False with name")
    progress = Progress(quiet)
    out_dir = Path(out_dir)
    obj_dir = out_dir if name is None else out_dir / name
    report = Report(out_dir=out_dir)
    if shared is None:  # else the caller, who commits, has finished the folders
        # (before correspondence.npz is read from there, and from the folder it is in)
        given = [Path(correspondence).parent] if isinstance(correspondence,
                                                            (str, os.PathLike)) else []
        report.notes += finish_interrupted(out_dir, *given, obj_dir)
    writers = output_formats(formats)
    with _timed(report, "load"):
        stored = _given_correspondence(correspondence, out_dir)
        if not poses:
            poses = _source_shape_keys(Path(stored.meta.get("source_path") or ""))
            shapes = True
            report.notes.append(_shape_keys_note(poses[0]))
        target, source = _target_mesh(stored), _source_reference(stored)
        pose_paths = [Path(os.path.abspath(p)) for p in poses]
        read = read_poses(pose_paths, source, progress) if pose_arrays is None else pose_arrays
        inputs = _transfer_inputs(correspondence, stored, target, pose_paths)
        obj_replaces = result_for(target.path)
        if any(fmt.name == "obj" for fmt in writers):
            refuse_early(shared or Staging(inputs),
                         [(obj_dir / f"{pose}.obj", obj_replaces) for pose in read.names])
    V_poses, solver_ = _scaled_and_factorised(
        stored, target, source, read.V, where=str(pose_paths[0].parent), pose_scale=pose_scale,
        shapes=shapes, constraints=constraints, solver=solver, pair_weight=pair_weight,
        progress=progress, report=report)
    header = _posed_header(target, read, stored.path,
                           fps=None if shapes else (fps or DEFAULT_FPS), name=name)
    kept = _Kept(len(read.names), shown=html, keep_results=keep_results,
                 compare_with=compare_with, V_target=stored.V_target)
    with _staging(shared, inputs, report) as stage:
        sinks = _opened_sinks(stage, out_dir, writers, header, obj_replaces, obj_dir=obj_dir,
                              link_materials=link_materials)
        downloads = _streamed(solver_, V_poses, header, sinks, kept, batch=batch,
                              progress=progress, report=report)
        if html:
            with _timed(report, "html"):
                report.index = _stage_pose_pages(stage, out_dir, stored, list(read.names),
                                                 kept, progress, downloads=downloads,
                                                 shapes=shapes, fps=fps)
    report.comparison = kept.comparison()
    return report, kept.results


def transfer_arrays(
    stored: StoredCorrespondence,
    V_poses: np.ndarray,
    *,
    shapes: bool = False,
    pose_scale: float | str | None = None,
    constraints: Constraints | None = None,
    solver: str | None = None,
    pair_weight: str | None = None,
    quiet: bool = True,
    where: str = "poses",
) -> tuple[Report, np.ndarray]:
    """``deftransfer transfer`` of poses given as arrays, without files: the target in
    every pose of ``V_poses`` (P, n, 3), in the source reference's vertex order.

    The same steps as :func:`run_transfer` (the pose scale check, ``still`` on for
    ``shapes``, one factorisation); ``where`` names the poses in warnings. The caller
    writes the results (the Blender add-on: as shape keys or a point cache).
    """
    report = Report(out_dir=stored.path.parent)
    target, source = _target_mesh(stored), _source_reference(stored)
    V = np.asarray(V_poses, np.float64)
    if V.ndim != 3 or V.shape[1:] != source.V.shape:
        raise PoseError(f"{where}: {V.shape[1] if V.ndim == 3 else '?'} vertices per pose, "
                          f"the source reference has {len(source.V)}; the poses must be of "
                          "the source reference", parameter="poses")
    V_poses, solver_ = _scaled_and_factorised(
        stored, target, source, V, where=where, pose_scale=pose_scale, shapes=shapes,
        constraints=constraints, solver=solver, pair_weight=pair_weight,
        progress=Progress(quiet), report=report)
    results = np.empty((len(V_poses), len(target.V), 3))
    with _timed(report, "transfer"):
        for i in range(0, len(V_poses), POSE_BATCH):
            results[i : i + POSE_BATCH] = solver_.transfer_many(V_poses[i : i + POSE_BATCH])
    report.counts.update(poses=len(V_poses), factorisations=solver_.factorisations)
    return report, results


def _scaled_and_factorised(
    stored: StoredCorrespondence, target: Mesh, source: Mesh, V: np.ndarray | Frames, *,
    where: str, pose_scale: float | str | None, shapes: bool, constraints: Constraints | None,
    solver: str | None, pair_weight: str | None, progress: Progress, report: Report,
) -> tuple[np.ndarray | Frames, Transfer]:
    """The poses at the source's size (lazy frames stay lazy) and the factorised
    transfer onto ``target`` (``still`` on for shapes)."""
    with _timed(report, "load"):
        V_poses, scale = scaled_poses(V, source, pose_scale, where)
    if shapes:
        constraints = (Constraints() if constraints is None else constraints).for_shapes()
    report.counts["pose_scale"] = scale
    return V_poses, _factorised(stored, target, constraints=constraints, solver=solver,
                                pair_weight=pair_weight, progress=progress, report=report)


def _source_shape_keys(source: Path, where: str = "no poses given") -> list[Path]:
    """The source reference as the pose file, when it holds morph targets (a glb).

    Raises
    ------
    ConfigError
        The source reference is of a format without morph targets (OBJ).
    """
    if source.name and pose_format(source).shape_keys:
        return [source]
    raise ConfigError(f"{where}; give the source poses to transfer (without poses, only a "
                      "glb, USD or FBX source reference's shape keys can be the poses)",
                      parameter="poses")


def _shape_keys_note(source: Path) -> str:
    return (f"{source}: no poses given: the source's morph targets (shape keys) are the "
            "poses, as shapes (blendshapes, still vertices on)")


def _given_correspondence(
    correspondence: str | os.PathLike | StoredCorrespondence | None, out_dir: Path
) -> StoredCorrespondence:
    """The correspondence given, or read from its file (by default ``out_dir``'s)."""
    if isinstance(correspondence, StoredCorrespondence):
        return correspondence
    return load_correspondence(correspondence or out_dir / CORRESPONDENCE_NAME)


def _transfer_inputs(
    correspondence: str | os.PathLike | StoredCorrespondence | None,
    stored: StoredCorrespondence,
    target: Mesh,
    pose_paths: Sequence[Path],
) -> list[tuple[str, str | os.PathLike | None]]:
    """A transfer's input files, as ``(role, path)``: no output may replace one."""
    loaded = None if isinstance(correspondence, StoredCorrespondence) else stored.path
    return [("correspondence file", loaded), ("target mesh", target.path),
            ("source mesh", stored.meta.get("source_path") or None),
            *(("pose", p) for p in pose_paths)]


def _factorised(
    stored: StoredCorrespondence, target: Mesh, *, constraints: Constraints | None,
    solver: str | None, pair_weight: str | None, progress: Progress, report: Report,
) -> Transfer:
    """The transfer of the correspondence onto ``target``, factorised once (its timing
    and counts go into ``report``)."""
    backend = solver or stored.settings.solver
    weighting = pair_weight or stored.settings.pair_weight
    with (_timed(report, "factorisation"),
          progress.step(f"factorising ({len(target.V)} vertices)")):
        solver_ = Transfer(
            V_source=stored.V_source, F_source=stored.F_source, V_target=target.V,
            F_target=target.F, pairs=stored.pairs, markers=stored.markers,
            similarity=stored.similarity, constraints=constraints, solver=backend,
            pair_weight=weighting,
        )
    report.counts.update(backend=solver_.backend, pair_weight=weighting)
    report.notes += slow_factorisation_notes(report.timings["factorisation"], solver_.backend)
    return solver_


class _Kept:
    """What a streamed transfer keeps of its poses: the evenly spaced sample the pages
    show (:func:`page_sample`), every result with ``keep_results``, and the distances
    to reference results (``compare_with``), summed as the results come."""

    def __init__(self, count: int, *, shown: bool, keep_results: bool,
                 compare_with: Sequence[Path], V_target: np.ndarray) -> None:
        self.count = count
        self.sample = page_sample(count) if shown else np.zeros(0, np.int64)
        self.source: np.ndarray | None = None
        self.target: np.ndarray | None = None
        self.results: np.ndarray | None = None
        self.keep_results = keep_results
        self.references = list(compare_with) if len(compare_with) == count else []
        self.diag = bbox_diagonal(V_target) if self.references else 1.0
        self.rms: list[float] = []
        self.worst: list[float] = []

    def add(self, start: int, V_source: np.ndarray, V_target: np.ndarray) -> None:
        """Keep what is needed of poses ``start`` to ``start + len(V_target)``."""
        stop = start + len(V_target)
        if self.keep_results:
            if self.results is None:
                self.results = np.empty((self.count, *V_target.shape[1:]))
            self.results[start:stop] = V_target
        if self.source is None:
            self.source = np.empty((len(self.sample), *V_source.shape[1:]))
            self.target = np.empty((len(self.sample), *V_target.shape[1:]))
        at = np.flatnonzero((self.sample >= start) & (self.sample < stop))
        self.source[at] = V_source[self.sample[at] - start]
        self.target[at] = V_target[self.sample[at] - start]
        if self.references:
            self._compare(start, V_target)

    def _compare(self, start: int, V_target: np.ndarray) -> None:
        """Per-vertex distance to the reference results (e.g. the paper's lion poses)."""
        for path, V in zip(self.references[start : start + len(V_target)], V_target,
                           strict=True):
            try:
                R = read_mesh(path).V
            except MeshError:
                R = None
            if R is None or R.shape != V.shape:
                self.references = []  # no comparison, as for a missing reference
                return
            d = V - R
            d -= d.mean(0)
            e = np.linalg.norm(d, axis=1) / self.diag * 100
            self.rms.append(float(np.sqrt((e**2).mean())))
            self.worst.append(float(e.max()))

    def comparison(self) -> dict:
        if not self.references or len(self.rms) != self.count:
            return {}
        return {"mean_rms_percent": float(np.mean(self.rms)),
                "mean_max_percent": float(np.mean(self.worst)),
                "max_percent": float(np.max(self.worst))}


def page_sample(count: int) -> np.ndarray:
    """The poses the pages of a transfer of ``count`` poses show: all of them up to
    :data:`~deftransfer.settings.PAGE_FRAMES`, else that many, evenly spaced (the
    first and the last included).

    >>> page_sample(4).tolist(), len(page_sample(2000)), page_sample(2000)[[0, -1]].tolist()
    ([0, 1, 2, 3], 200, [0, 1999])
    """
    return evenly_spaced(count, PAGE_FRAMES)


def _posed_header(
    target: Mesh, read: SourcePoses, corr_path: Path, *, fps: float | None,
    name: str | None = None
) -> PoseHeader:
    """The results as poses of the target, named after the source poses, each one's
    OBJ header naming the pose and the correspondence it came from; the one-file
    formats' files are called ``name`` (default: after the target)."""
    return PoseHeader(
        mesh=target, names=read.names,
        comments=tuple(_obj_header(target, label, corr_path) for label in read.labels),
        name=name or _results_name(target), fps=fps,
    )


def _opened_sinks(stage: Staging, out_dir: Path, writers: Sequence[Format], header: PoseHeader,
                  obj_replaces: Replaces, *, obj_dir: Path | None = None,
                  link_materials: bool = False) -> list[tuple[Format, Sink]]:
    """A streaming writer per format, writing into files staged in ``stage`` (the OBJs
    in ``obj_dir``, default ``out_dir``, with the target's materials copied beside them,
    or linked with ``link_materials``)."""
    sinks = []
    obj_dir = obj_dir or out_dir
    for fmt in writers:
        replaces = format_result_for(fmt, header.mesh, obj_replaces)
        posed, folder = header, out_dir
        if fmt.name == "obj":  # OBJ files name the target's material files from the folder
            mesh = (with_materials_for(header.mesh, obj_dir) if link_materials
                    else _with_copied_materials(stage, header.mesh, obj_dir))
            posed = dataclasses.replace(header, mesh=mesh)
            folder = obj_dir

        def new_file(name: str, replaces: Replaces | None = replaces,
                     folder: Path = folder) -> StagedFile:
            return stage.open(folder / name, replaces=replaces)

        sinks.append((fmt, opener(fmt)(new_file, posed)))
    return sinks


def _with_copied_materials(stage: Staging, mesh: Mesh, obj_dir: Path) -> Mesh:
    """``mesh`` with its material libraries (and the textures they name) copied into
    ``obj_dir``, staged in ``stage``, when that is not the target's own folder; its
    ``mtllib`` lines name the copies. A copy replaces only a copy deftransfer made (or
    a texture file of the same bytes)."""
    if mesh.path is None or mesh.layout is None:
        return mesh
    folder = Path(os.path.abspath(mesh.path)).parent
    if folder == Path(os.path.abspath(obj_dir)):
        return mesh
    copied: dict[str, str] = {}

    def copy(name: str) -> str:
        if name not in copied:
            library = library_copy(folder, name)
            copied[name] = name if library is None else library.name
            if library is not None:
                _stage_library(stage, library, obj_dir)
        return copied[name]

    return with_mtllib_renamed(mesh, copy)


def _stage_library(stage: Staging, library: LibraryCopy, obj_dir: Path) -> None:
    mtl = obj_dir / library.name
    named = {os.path.normcase(os.path.abspath(obj_dir / name)) for name, _ in library.textures}

    def ours(path: Path) -> bool:  # a texture a copied library there names, or the same bytes
        if copied_library(mtl) and os.path.normcase(os.path.abspath(path)) in named:
            return True
        return False

    stage.add(mtl, library.data, replaces=copied_library)
    for name, source in dict(library.textures).items():
        target = obj_dir / name
        if target.exists() and os.path.samefile(target, source):
            continue  # the texture itself (results in its folder): nothing to copy
        with stage.open(target, replaces=lambda p, s=source: ours(p) or filecmp.cmp(
                p, s, shallow=False)) as fh, open(source, "rb") as src:
            shutil.copyfileobj(src, fh, 1 << 22)


def _streamed(solver_: Transfer, V_poses: np.ndarray | Frames, header: PoseHeader,
              sinks: list[tuple[Format, Sink]], kept: _Kept, *, batch: int, progress: Progress,
              report: Report) -> list[tuple[str, str]]:
    """Transfer the poses ``batch`` at a time, each batch written by every sink as it is
    done (on a failure, the sinks are aborted); returns the index's links to the one-file
    formats' files."""
    comments = header.comments or ("",) * len(header.names)
    P = len(header.names)
    with contextlib.ExitStack() as failed:
        for _, sink in sinks:
            failed.callback(sink.abort)
        with progress.bar(P, "transferring") as bar:
            for i in range(0, P, batch):
                with _timed(report, "load"):
                    V = np.asarray(V_poses[i : i + batch], np.float64)
                with _timed(report, "transfer"):
                    R = solver_.transfer_many(V)
                with _timed(report, "write"):
                    for _, sink in sinks:
                        sink.write(R, header.names[i : i + batch], comments[i : i + batch])
                kept.add(i, V, R)
                bar.update(len(V))
        failed.pop_all()  # every pose written: the sinks are closed below
    # after the poses: their still vertices may need factorisations of their own
    report.counts.update(poses=P, factorisations=solver_.factorisations)
    downloads = []
    with _timed(report, "write"):
        for fmt, sink in sinks:
            for name, size in sink.close():
                if fmt.name != "obj":
                    downloads.append((f"{name} ({size / 1e6:.2f} MB)", name))
    return downloads


def _results_name(target: Mesh) -> str:
    """File name (no suffix) of the one-file formats: the target's, or "poses" (made safe
    as a link of the index, as page names are)."""
    from .web import page_name

    stem = target.path.stem if target.path else "poses"
    stem = f"{stem}-poses" if stem == Path(CORRESPONDENCE_NAME).stem else stem
    return page_name(stem)[: -len(".html")]


def run_config(
    config_path: str | os.PathLike,
    *,
    out_dir: str | os.PathLike,
    settings_file: str | os.PathLike | None = None,
    overrides: dict | None = None,
    pose_scale: float | str | None = None,
    html: bool = True,
    quiet: bool = True,
    constraints: Constraints | None = None,
    replace_constraints: bool = False,
    formats: str | Sequence[str] | None = None,
    fps: float | None = None,
    shapes: bool | None = None,
    strict: bool = False,
    link_materials: bool = False,
) -> tuple[Report, Report, dict]:
    """``deftransfer run``: correspond and transfer a config's poses in one go.

    ``constraints`` replace the config's ``constraints:`` fields they set (follow,
    fixed, still), or all of them with ``replace_constraints``. ``formats``, ``fps``
    and ``shapes`` (see :func:`run_transfer`) override the config's ``output:`` section.
    """
    finished = finish_interrupted(Path(out_dir))
    config = read_config(config_path)
    source_poses = config.source_poses or _source_shape_keys(
        config.source_reference, f"{config.path}: source.poses is empty")
    # The source's own morph targets are shape keys: independent shapes.
    as_shapes = True if not config.source_poses else (
        config.shapes if shapes is None else shapes)
    base = Settings.from_mapping(config.settings, f"{config.path}: settings")
    settings = load_settings(settings_file, base=base, **(overrides or {}))
    # Check the poses before the expensive step; commit nothing until all is done.
    source = read_mesh(config.source_reference)
    poses = read_poses(source_poses, source, Progress(quiet))
    inputs = [("config", config.path), ("source mesh", config.source_reference),
              ("target mesh", config.target_reference), ("marker file", config.markers_path),
              ("settings file", settings_file),
              *(("pose", p) for p in source_poses),
              *(("target pose", p) for p in config.target_poses)]
    with Staging(inputs) as stage:
        # A result that would replace an input (--out in the poses' folder) is refused
        # before the correspondence, not after it (whether other files there may be
        # replaced is checked once the inputs are known to be good).
        refuse_early(stage, [(Path(out_dir) / f"{name}.obj", lambda path: True)
                             for name in poses.names])
        rep_c, stored = run_correspond(
            source, config.target_reference, config.markers,
            out_dir=out_dir, settings=settings, html=html, quiet=quiet,
            markers_name=f"{config.path}: markers", shared=stage, strict=strict,
        )
        rep_t, _ = run_transfer(
            source_poses, out_dir=out_dir, correspondence=stored,
            pose_scale=pose_scale if pose_scale is not None else config.pose_scale,
            html=html, quiet=quiet, shared=stage, pose_arrays=poses,
            constraints=merged_constraints(Constraints() if replace_constraints
                                           else config.constraints, constraints),
            formats=formats or config.formats, fps=fps or config.fps,
            shapes=as_shapes, keep_results=False, compare_with=config.target_poses,
            link_materials=link_materials,
        )
        files = stage.commit()
    if not config.source_poses:
        rep_t.notes.insert(0, _shape_keys_note(source_poses[0]))
    rep_c.notes[:0] = finished
    if any(_FAST_HINT in note for note in rep_c.notes):  # one hint for both steps
        rep_t.notes = [note for note in rep_t.notes if _FAST_HINT not in note]
    rep_c.files = [f for f in files if f.name.startswith("correspondence")]
    rep_t.files = [f for f in files if f not in rep_c.files]
    return rep_c, rep_t, rep_t.comparison


def run_view(out_dir: str | os.PathLike) -> Report:
    """``deftransfer view``: the results page of ``out_dir`` (``report.index``), after
    finishing what a run stopped during its commit left there.

    Raises
    ------
    ConfigError
        The folder has no ``index.html``.
    """
    report = Report(out_dir=Path(out_dir))
    report.notes += finish_interrupted(report.out_dir)
    index = report.out_dir.resolve() / "index.html"
    if not index.is_file():
        raise ConfigError(
            f"{index}: no results page here; run deftransfer transfer (or run) with --out "
            f"{out_dir} first"
        )
    report.index = index
    return report


def merged_constraints(base: Constraints, override: Constraints | None) -> Constraints:
    """``base`` with the fields ``override`` sets (non-empty follow or fixed, a still tolerance)."""
    if override is None:
        return base
    return Constraints(
        follow=override.follow if len(override.follow) else base.follow,
        fixed=override.fixed if len(override.fixed) else base.fixed,
        still=override.still if override.still is not None else base.still,
    )


# --------------------------------------------------------------------------------------
# HTML pages (web turns arrays into pages; this decides which and where)


def _stage_correspondence_page(stage: Staging, out_dir: Path, stored: StoredCorrespondence,
                               fit: diagnostics.FitReport | None = None,
                               marker_fit: diagnostics.MarkerFit | None = None):
    from . import web

    stage.add(out_dir / "plotly.min.js", None, writer=web.write_plotly_js,
              replaces=web.is_plotly_js)
    worst = None
    if marker_fit is not None:
        ks = marker_fit.worst(3)
        worst = [(int(k), *map(int, stored.markers[k]), float(marker_fit.residuals[k]))
                 for k in ks]
    html = web.correspondence_html(
        V_source_deformed=stored.V_source_deformed, F_source=stored.F_source,
        V_target=stored.V_target, F_target=stored.F_target, pairs=stored.pairs,
        markers=stored.markers,
        similarity=stored.meta["stats"].get("rotation", {}).get("summary")
        or stored.similarity.summary(),
        target_distance=None if fit is None else fit.target_distance, worst_markers=worst,
        frame=stored.similarity.rotation,
    )
    stage.add(out_dir / "correspondence.html", html.encode())


def _stage_pose_pages(
    stage: Staging,
    out_dir: Path,
    stored: StoredCorrespondence,
    names: list[str],
    kept: _Kept,
    progress: Progress,
    downloads: Sequence[tuple[str, str]] = (),
    shapes: bool = False,
    fps: float | None = None,
) -> Path:
    """Stage the reference pair's page, the animation (not for independent shapes) and a
    page per pose; the index, linking them, is built at commit time. Returns its path.

    A clip of more than :data:`~deftransfer.settings.PAGE_FRAMES` poses gets an
    animation of that many, evenly spaced (``kept.sample``; it says so and plays at the
    clip's speed), and no page per pose (the index says so)."""
    from . import web

    stage.add(out_dir / "plotly.min.js", None, writer=web.write_plotly_js,
              replaces=web.is_plotly_js)
    frame = stored.similarity.rotation
    links = [("Reference pair", "reference.html")]
    stage.add(out_dir / "reference.html", web.pose_html(
        V_source=stored.V_source, F_source=stored.F_source, V_target=stored.V_target,
        F_target=stored.F_target, title="Reference pair", markers=stored.markers,
        frame=frame).encode())
    with_correspondence = stage.has(out_dir / "correspondence.html")
    shown = [names[k] for k in kept.sample]
    every = len(shown) == len(names)
    with progress.bar(len(shown) * every + (not shapes), "writing HTML") as bar:
        if not shapes:  # independent shapes are no sequence to play
            title, speed = "Animation", fps
            if not every:
                title = f"Animation (showing {len(shown)} of {len(names)} frames, evenly spaced)"
                speed = None if fps is None else fps * len(shown) / len(names)
            links.append(("Animation of all poses" if every else
                          f"Animation of {len(shown)} of the {len(names)} poses", "animation.html"))
            stage.add(out_dir / "animation.html", web.animation_html(
                F_source=stored.F_source, F_target=stored.F_target, source_frames=kept.source,
                target_frames=kept.target, names=shown, fps=speed, frame=frame,
                title=title).encode())
            bar.update()
        for name, Vs, Vt in zip(shown, kept.source, kept.target, strict=True):
            if not every:
                break
            page = web.page_name(name)
            stage.add(out_dir / page, web.pose_html(
                V_source=Vs, F_source=stored.F_source, V_target=Vt, F_target=stored.F_target,
                title=name, frame=frame).encode())
            links.append((name, page))
            bar.update()

    stage.add(out_dir / "index.html", None, last=lambda: _index_page(
        out_dir, stored, names, links, with_correspondence=with_correspondence,
        downloads=downloads, shapes=shapes, results=kept.target, shown=shown))
    return out_dir / "index.html"


def _index_page(
    out_dir: Path, stored: StoredCorrespondence, names: list[str],
    links: list[tuple[str, str]], *, with_correspondence: bool,
    downloads: Sequence[tuple[str, str]], shapes: bool, results: np.ndarray,
    shown: list[str],
) -> bytes:
    """The index, built at commit time, under the folder lock: it links this run's pages
    (``links``, the reference pair's first) and what is in the folder, including what
    other runs wrote meanwhile; for independent shapes, it shows them (``results``, the
    poses ``shown``)."""
    from . import web

    frame = stored.similarity.rotation
    have = links[:1]
    if with_correspondence or (out_dir / "correspondence.html").is_file():
        have.append(("Correspondence", "correspondence.html"))
    have += links[1:]
    earlier = []  # poses that earlier (or concurrent) transfers wrote into this folder
    for obj in sorted(out_dir.glob("*.obj")):
        page = web.page_name(obj.stem)
        if obj.stem not in names and (out_dir / page).is_file():
            earlier.append((f"{obj.stem} (earlier transfer)", page))
    kind = "shapes" if shapes else "poses"
    summary = (f"{len(names)} {kind} transferred; target {len(stored.V_target)} vertices, "
               f"{len(stored.F_target)} triangles")
    if earlier:
        summary += f"; {len(earlier)} poses from earlier transfers into this folder"
    if len(shown) < len(names):
        summary += (f"; no page per pose for more than {PAGE_FRAMES} {kind} (the "
                    f"{'page shows' if shapes else 'animation shows'} {len(shown)} of them, "
                    "evenly spaced)")
    every = have + earlier + list(downloads)
    if shapes:  # independent shapes: the index mixes them, a weight slider per shape
        page = web.blendshapes_html(
            V_target=stored.V_target, F_target=stored.F_target, shapes=results,
            names=shown, title="deftransfer blendshapes", links=every, summary=summary,
            frame=frame)
    else:
        page = web.index_html(title="deftransfer results", links=every, summary=summary)
    return page.encode()


# --------------------------------------------------------------------------------------
# The Blender add-on


def run_blender_addon(out_dir: str | os.PathLike) -> Report:
    """``deftransfer blender``: write ``out_dir/deftransfer_blender.zip``, the add-on to
    install in Blender (Edit > Preferences > Add-ons > Install from Disk). It replaces
    only an add-on zip this command wrote."""
    from .io import ZIP_NAME, addon_zip_bytes, is_addon_zip

    out_dir = Path(out_dir)
    report = Report(out_dir=out_dir)
    report.notes += finish_interrupted(out_dir)
    with Staging() as stage:
        stage.add(out_dir / ZIP_NAME, addon_zip_bytes(), replaces=is_addon_zip)
        report.files = stage.commit()
    return report

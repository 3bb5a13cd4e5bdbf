"""The one place that chains the steps, reports progress and writes outputs.

Every command reads and checks all its inputs first, computes, then stages all
its outputs as temporary files and renames them into place together: a failure
leaves no result behind and never destroys an earlier one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from . import __version__, diagnostics
from .correspondence import correspond
from .errors import (
    ConfigError,
    CorrespondenceError,
    DeftransferError,
    DeftransferWarning,
    MarkerError,
    MeshError,
)
from .geometry import bbox_diagonal, surface_size
from .io import (
    CORRESPONDENCE_NAME,
    DEFAULT_FPS,
    ObjMesh,
    PoseSet,
    Staging,
    StoredCorrespondence,
    correspondence_bytes,
    correspondence_target,
    load_correspondence,
    mesh_from_arrays,
    output_formats,
    pose_format,
    read_config,
    read_markers,
    read_obj,
    read_yaml_mapping,
    reread_obj,
    result_header,
    result_target,
    stored_correspondence,
    with_materials_for,
)
from .io.atomic import previous_result
from .settings import POSE_BATCH, Constraints, Settings
from .similarity import SNAP_NOTE_DEGREES, Similarity, rotation_text
from .transfer import Transfer
from .validate import checked_markers

#: Poses whose best-fit scale to the reference is outside this range get a warning.
POSE_SCALE_TOLERANCE = (0.8, 1.25)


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


class _Progress:
    """Progress on stderr for steps that take more than ``delay`` seconds (none when quiet).

    On a terminal: tqdm bars with the rate and the time left. Elsewhere (a log file,
    a pipe, CI): plain lines, at most one every ``interval`` seconds and a last one
    when the step ends, never ``\\r`` redraws.
    """

    def __init__(self, quiet: bool, *, stream=None, delay: float = 1.0,
                 interval: float = 10.0) -> None:
        self.quiet = quiet
        self.stream = stream
        self.delay = delay
        self.interval = interval

    def _stream(self):
        import sys

        return self.stream if self.stream is not None else sys.stderr

    def _terminal(self) -> bool:
        isatty = getattr(self._stream(), "isatty", None)
        return bool(isatty and isatty())

    def bar(self, total: int, desc: str, unit: str = "step"):
        if self.quiet:  # not even imported: tqdm costs 70 ms of start-up
            return _NoBar()
        if not self._terminal():
            return _LineBar(self._stream(), total, desc, unit, self.delay, self.interval)
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, delay=self.delay, leave=False, unit=unit,
                    dynamic_ncols=True, file=self._stream(),
                    bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} "
                    "[{elapsed} elapsed, {remaining} left, {rate_fmt}]")

    @contextlib.contextmanager
    def step(self, desc: str):
        """One long call with no steps to count (a factorisation): its elapsed time, on
        a terminal redrawn every half second once it passes ``delay``; elsewhere one
        line when it ends."""
        if self.quiet:
            yield
            return
        t0 = time.perf_counter()
        if not self._terminal():
            yield
            elapsed = time.perf_counter() - t0
            if elapsed >= self.delay:
                _write_line(self._stream(), f"{desc}: done in {_duration(elapsed)}")
            return
        import threading

        from tqdm import tqdm

        done = threading.Event()
        bar = tqdm(total=None, desc=desc, delay=self.delay, leave=False, file=self._stream(),
                   dynamic_ncols=True, bar_format="{desc}: {elapsed} elapsed")

        def redraw() -> None:
            if not done.wait(self.delay):
                while not done.wait(0.5):
                    bar.refresh()

        thread = threading.Thread(target=redraw, daemon=True)
        thread.start()
        try:
            yield
        finally:
            done.set()
            thread.join()
            bar.close()


def _write_line(stream, text: str) -> None:
    stream.write(text + "\n")
    stream.flush()


def _duration(seconds: float) -> str:
    return f"{seconds:.1f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


class _LineBar:
    """A progress bar as plain lines: ``desc: 3/8 steps, 1.2 s/step, about 6 s left``."""

    def __init__(self, stream, total: int, desc: str, unit: str, delay: float,
                 interval: float) -> None:
        self.stream, self.total, self.desc, self.unit = stream, total, desc, unit
        self.delay, self.interval = delay, interval
        self.n = 0
        self.t0 = time.perf_counter()
        self.last: float | None = None  # when the last line was written
        self.last_n = 0

    def __enter__(self) -> _LineBar:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.last is not None and self.n != self.last_n:
            self._line(time.perf_counter())

    def update(self, n: int = 1) -> None:
        self.n += n
        now = time.perf_counter()
        if now - self.t0 < self.delay:
            return
        if self.last is None or now - self.last >= self.interval or self.n >= self.total:
            self._line(now)

    def _line(self, now: float) -> None:
        elapsed = now - self.t0
        text = f"{self.desc}: {self.n}/{self.total} {self.unit}s"
        if self.n:
            per = elapsed / self.n
            text += f", {_duration(per)}/{self.unit}" if per >= 1 else \
                f", {1 / per:.1f} {self.unit}s/s"
            left = (self.total - self.n) * per
            text += f", about {_duration(left)} left" if self.n < self.total else \
                f", done in {_duration(elapsed)}"
        _write_line(self.stream, text)
        self.last, self.last_n = now, self.n


class _NoBar:
    """What a tqdm bar offers the pipeline, doing nothing."""

    def __enter__(self) -> _NoBar:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def update(self, n: int = 1) -> None:
        pass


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
# Poses


def pose_scale_estimate(V_reference: np.ndarray, F: np.ndarray, poses: np.ndarray) -> float:
    """The factor that brings ``poses`` to the reference's size.

    The median, over every edge of every pose, of the reference edge length over
    the pose's: articulation bends a mesh but hardly stretches its edges, so this
    finds an export scale even when every pose differs from the reference (for
    the low-poly cat's run cycle it gives 10.00, where best-fit similarities
    give 7.1 to 10.7 depending on the frame).
    """
    E = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), 1), axis=0)
    ref = np.linalg.norm(V_reference[E[:, 0]] - V_reference[E[:, 1]], axis=1)
    posed = np.linalg.norm(poses[:, E[:, 0]] - poses[:, E[:, 1]], axis=2)
    ok = (posed > 0) & (ref > 0)[None, :]
    if not ok.any():
        return 1.0
    return float(np.median((ref[None, :] / np.where(ok, posed, 1.0))[ok]))


@dataclasses.dataclass(frozen=True, eq=False)
class SourcePoses:
    """The source poses of a transfer, read and checked against the source reference."""

    V: np.ndarray  # (P, n, 3)
    names: tuple[str, ...]  # output files and morph targets are named after these
    labels: tuple[str, ...]  # where each came from ("walk_03.obj", "run.pc2 (run-0003)")


def read_poses(
    paths: Sequence[Path], reference: ObjMesh, progress: _Progress
) -> SourcePoses:
    """Read and check every pose file against the source reference.

    A file holds one pose (OBJ) or several (glb, pc2, mdd, npz: see
    :mod:`deftransfer.io.formats`); pose names must be unique.
    """
    names: list[str] = []
    labels: list[str] = []
    blocks: list[np.ndarray] = []
    seen: dict[str, Path] = {}
    with progress.bar(len(paths), "reading poses") as bar:
        for p in paths:
            p = Path(p)
            got, V = pose_format(p).read(p, reference)
            for name in got:
                if name in seen:
                    raise ConfigError(
                        f"{p}: has the same name as {seen[name]}; outputs are named after the "
                        "pose files, so rename one" if got == [p.stem] else
                        f"{p}: pose {name!r} has the same name as one of {seen[name]}; outputs "
                        "are named after the poses, so rename one"
                    )
                seen[name] = p
            names += got
            labels += [p.name] if len(got) == 1 else [f"{p.name} ({n})" for n in got]
            blocks.append(V)
            bar.update()
    return SourcePoses(V=np.concatenate(blocks) if blocks else np.empty(
        (0, len(reference.V), 3)), names=tuple(names), labels=tuple(labels))


def _scaled_poses(
    poses: np.ndarray, reference: ObjMesh, pose_scale: float | str | None, where: str
) -> tuple[np.ndarray, float]:
    estimate = pose_scale_estimate(reference.V, reference.F, poses)
    if pose_scale == "auto":
        return poses * estimate, estimate
    if pose_scale is not None:
        return poses * float(pose_scale), float(pose_scale)
    lo, hi = POSE_SCALE_TOLERANCE
    if not lo <= estimate <= hi:
        warnings.warn(
            f"{where}: the poses are about {1 / estimate:.3g} times the size of the source "
            f"reference (median edge-length ratio {estimate:.3g}); if they were exported at "
            f"another scale, pass --pose-scale {estimate:.3g} (or auto), or set "
            "source: pose_scale: in the config",
            DeftransferWarning,
            stacklevel=2,
        )
    return poses, 1.0


# --------------------------------------------------------------------------------------
# Commands


def _target_mesh(stored: StoredCorrespondence) -> ObjMesh:
    """The target OBJ (for its layout), checked to be the one corresponded."""
    path = Path(stored.meta.get("target_path") or "")
    if not stored.meta.get("target_path"):
        return mesh_from_arrays(stored.V_target, stored.F_target)
    try:
        target = reread_obj(path, V=stored.V_target, F=stored.F_target,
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


def _source_reference(stored: StoredCorrespondence) -> ObjMesh:
    mesh = mesh_from_arrays(stored.V_source, stored.F_source)
    name = Path(stored.meta.get("source_path") or "source reference")
    return dataclasses.replace(
        mesh, faces_digest=stored.meta.get("source_faces_digest", ""), path=name
    )


def _obj_header(target: ObjMesh, pose: str, corr_path: Path) -> str:
    return result_header(target=target.path, pose=pose, correspondence=corr_path.name,
                         version=__version__)


# What an output may replace: a previous result of this tool for the same target
# (the staging layer refuses inputs and everything else).


def _result_for(target_path: Path | None):
    """``replaces`` for result OBJs: the header names the same target."""
    from .errors import printable

    def replaces(path: Path) -> bool:
        named = result_target(path)
        if named is None:
            return False
        if target_path is None:
            return True
        if named.startswith("/"):
            return named == printable(os.path.abspath(target_path))
        return named == printable(Path(target_path).name)  # written by an older version

    return replaces


def _correspondence_for(target_path: Path | None):
    """``replaces`` for correspondence files: one made for the same target (or a damaged
    one of this tool, whose target cannot be read)."""
    want = os.path.abspath(target_path) if target_path else ""

    def replaces(path: Path) -> bool:
        recorded = correspondence_target(path)
        return previous_result(path) if recorded is None else recorded == want

    return replaces


def _format_result_for(fmt, target: ObjMesh, obj_replaces):
    """``replaces`` for the files of result format ``fmt``: OBJs by their header; a
    one-file format if its own reader reads it as poses of this target."""
    if fmt.name == "obj":
        return obj_replaces
    if fmt.read is None:
        return None  # the staging layer's default: the file says "deftransfer"

    def replaces(path: Path) -> bool:
        try:
            fmt.read(path, target)
        except DeftransferError:
            return False
        return True

    return replaces


def _refuse_early(stage: Staging, checks) -> None:
    """Refuse outputs that may not be written before the long computation, not after."""
    for path, replaces in checks:
        stage.check(path, replaces)


def run_correspond(
    source_path: str | os.PathLike | ObjMesh,
    target_path: str | os.PathLike,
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

    With ``shared``, outputs are staged there and committed by the caller. The
    marker checks (:mod:`deftransfer.diagnostics`) warn (DeftransferWarning); with
    ``strict`` they raise a MarkerError instead and nothing is written.
    """
    progress = _Progress(quiet)
    out_dir = Path(out_dir)
    report = Report(out_dir=out_dir)
    t0 = time.perf_counter()
    source = source_path if isinstance(source_path, ObjMesh) else read_obj(source_path)
    target = read_obj(target_path)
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
    report.timings["load"] = time.perf_counter() - t0
    inputs = [("source mesh", source.path), ("target mesh", target.path),
              ("marker file", None if isinstance(markers, np.ndarray) else markers)]
    corr_replaces = _correspondence_for(target.path)
    settings = settings or Settings()
    t0 = time.perf_counter()
    findings = diagnostics.marker_findings(V_source=source.V, F_source=source.F,
                                           V_target=target.V, F_target=target.F, markers=M,
                                           where=where)
    _warn_findings(findings, strict, where)

    t0 = time.perf_counter()
    with progress.bar(len(settings.w_closest), "correspondence") as bar:
        corr = correspond(
            V_source=source.V, F_source=source.F, V_target=target.V, F_target=target.F,
            markers=M, settings=settings, progress=lambda done, total, msg: bar.update(),
            names=(str(source.path or "source"), str(target.path or "target")),
        )
    report.timings["correspondence"] = time.perf_counter() - t0
    report.timings.update(corr.timings)
    t0 = time.perf_counter()
    fit = diagnostics.fit_findings(V_source_deformed=corr.V_source_deformed, F_source=source.F,
                                   V_target=target.V, F_target=target.F, pairs=corr.pairs,
                                   where=str(target.path or "target"), target_distance=html)
    after = fit.findings
    if after:  # name the cause, if it is too few markers
        after = after + diagnostics.coverage_findings(V_source=source.V, F_source=source.F,
                                                      markers=corr.markers, where=where)
    _warn_findings(after, strict, where)
    marker_fit = diagnostics.marker_fit(V_source=source.V, V_target=target.V, markers=corr.markers,
                                        size=surface_size(target.V, target.F))
    report.timings["checks"] = time.perf_counter() - t0
    report.counts["warnings"] = len(findings) + len(after)
    report.counts.update(
        pairs=len(corr.pairs),
        target_unmatched=corr.stats["target_triangles"] - corr.stats["target_triangles_matched"],
        target_triangles=corr.stats["target_triangles"],
        markers=len(corr.markers),
        similarity=corr.stats["rotation"]["summary"],
    )
    report.notes += _rotation_notes(corr.stats["rotation"], corr.similarity, where)
    stored = stored_correspondence(
        out_dir / CORRESPONDENCE_NAME, source=source, target=target, pairs=corr.pairs,
        markers=corr.markers, V_source_deformed=corr.V_source_deformed,
        settings=corr.settings.to_dict(), stats=corr.stats, similarity=corr.similarity,
    )
    data = correspondence_bytes(stored)
    with contextlib.ExitStack() as stack:
        stage = shared if shared is not None else stack.enter_context(Staging())
        stage.protect(*inputs)
        stage.add(out_dir / CORRESPONDENCE_NAME, data, replaces=corr_replaces)
        if html:
            t0 = time.perf_counter()
            _stage_correspondence_page(stage, out_dir, stored, fit, marker_fit)
            report.timings["html"] = time.perf_counter() - t0
        if shared is None:
            report.files = stage.commit()
    return report, stored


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


def _warn_findings(findings: list[diagnostics.Finding], strict: bool, where: str) -> None:
    """Each finding as a DeftransferWarning; with ``strict``, then an error."""
    for finding in findings:
        warnings.warn(finding.message, DeftransferWarning, stacklevel=3)
    if strict and findings:
        raise diagnostics.strict_error(findings, where)


def run_markers(
    source_path: str | os.PathLike,
    target_path: str | os.PathLike,
    markers: str | os.PathLike | None = None,
    *,
    out_dir: str | os.PathLike,
) -> Report:
    """``deftransfer markers``: write ``out_dir/markers.html``, the marker picker.

    With ``markers`` (a marker file in any accepted format) the page starts from
    its pairs. The mirror helper is offered when both meshes have a plane of
    mirror symmetry.
    """
    from . import web
    from .symmetry import mirror_symmetry

    out_dir = Path(out_dir)
    report = Report(out_dir=out_dir)
    t0 = time.perf_counter()
    source, target = read_obj(source_path), read_obj(target_path)
    M = None
    if markers is not None:
        M = checked_markers(read_markers(markers), n_source=len(source.V),
                            n_target=len(target.V), where=f"{markers}: markers")
    report.timings["load"] = time.perf_counter() - t0
    # A file to fix: say what looks wrong in it, here and on the page.
    findings = [] if M is None else diagnostics.marker_findings(
        V_source=source.V, F_source=source.F, V_target=target.V, F_target=target.F, markers=M,
        where=f"{markers}: markers")
    _warn_findings(findings, False, "")
    t0 = time.perf_counter()
    sym_s, sym_t = mirror_symmetry(source.V), mirror_symmetry(target.V)
    report.timings["symmetry"] = time.perf_counter() - t0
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
        save_hint=hint, warnings=[f.message for f in findings],
    )
    with Staging() as stage:
        stage.add(out_dir / "plotly.min.js", None, writer=web.write_plotly_js,
                  replaces=web.is_plotly_js)
        stage.add(out_dir / "markers.html", html.encode())
        report.files = stage.commit()
    report.timings["html"] = time.perf_counter() - t0
    report.index = out_dir / "markers.html"
    return report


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
) -> tuple[Report, np.ndarray]:
    """``deftransfer transfer``: write ``out_dir/<pose>.obj`` for every pose (and pages).

    ``formats`` names the result formats (default OBJ; see
    :func:`deftransfer.io.output_formats`): ``glb``, ``pc2``, ``mdd`` and ``npz``
    write one file, named after the target, for all poses. The poses are frames
    of a sequence played at ``fps`` (default 30), or with ``shapes`` independent
    shapes (blendshapes: no animation, and a page with a weight slider per shape).
    With ``shared``, outputs are staged there and committed by the caller;
    ``pose_arrays`` are the poses already read (and checked) by the caller;
    ``fps``, the poses' frame rate when known, is the animation page's speed.
    """
    progress = _Progress(quiet)
    out_dir = Path(out_dir)
    report = Report(out_dir=out_dir)
    if not poses:
        raise ConfigError("no poses given; give the source poses to transfer", parameter="poses")
    writers = output_formats(formats)
    t0 = time.perf_counter()
    if isinstance(correspondence, StoredCorrespondence):
        stored = correspondence
    else:
        stored = load_correspondence(correspondence or out_dir / CORRESPONDENCE_NAME)
    target = _target_mesh(stored)
    source = _source_reference(stored)
    pose_paths = [Path(os.path.abspath(p)) for p in poses]
    read = read_poses(pose_paths, source, progress) if pose_arrays is None else pose_arrays
    loaded = None if isinstance(correspondence, StoredCorrespondence) else stored.path
    inputs = [("correspondence file", loaded), ("target mesh", target.path),
              ("source mesh", stored.meta.get("source_path") or None),
              *(("pose", p) for p in pose_paths)]
    obj_replaces = _result_for(target.path)
    if any(fmt.name == "obj" for fmt in writers):
        _refuse_early(shared or Staging(inputs),
                      [(out_dir / f"{name}.obj", obj_replaces) for name in read.names])
    V_poses, scale = _scaled_poses(read.V, source, pose_scale, str(pose_paths[0].parent))
    if shapes:
        constraints = (Constraints() if constraints is None else constraints).for_shapes()
    report.timings["load"] = time.perf_counter() - t0
    report.counts["pose_scale"] = scale

    t0 = time.perf_counter()
    backend = solver or stored.settings.solver
    with progress.step(f"factorising ({len(target.V)} vertices)"):
        solver_ = Transfer(
            V_source=stored.V_source, F_source=stored.F_source, V_target=target.V,
            F_target=target.F, pairs=stored.pairs, markers=stored.markers,
            similarity=stored.similarity, constraints=constraints, solver=backend,
        )
    report.timings["factorisation"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    results = np.empty((len(V_poses), len(target.V), 3))
    batch = POSE_BATCH
    with progress.bar(len(V_poses), "transferring") as bar:
        for i in range(0, len(V_poses), batch):
            results[i : i + batch] = solver_.transfer_many(V_poses[i : i + batch])
            bar.update(len(V_poses[i : i + batch]))
    report.timings["transfer"] = time.perf_counter() - t0
    report.counts.update(poses=len(V_poses), backend=solver_.backend,
                         factorisations=solver_.factorisations)

    corr_path = stored.path
    with contextlib.ExitStack() as stack:
        stage = shared if shared is not None else stack.enter_context(Staging())
        stage.protect(*inputs)
        t0 = time.perf_counter()
        downloads = []
        posed = PoseSet(
            mesh=target, V_poses=results, names=read.names,
            comments=tuple(_obj_header(target, label, corr_path) for label in read.labels),
            name=_results_name(target), fps=None if shapes else (fps or DEFAULT_FPS),
        )
        # OBJ files name the target's material files from the results folder.
        posed_obj = dataclasses.replace(posed, mesh=with_materials_for(target, out_dir))
        for fmt in writers:
            replaces = _format_result_for(fmt, target, obj_replaces)
            with progress.bar(len(V_poses), f"writing {fmt.name}") as bar:
                files = stack.enter_context(contextlib.closing(
                    fmt.write(posed_obj if fmt.name == "obj" else posed)))
                for name, data in files:
                    stage.add(out_dir / name, data, replaces=replaces)
                    if fmt.name != "obj":
                        downloads.append((f"{name} ({len(data) / 1e6:.2f} MB)", name))
                    bar.update()
        report.timings["write"] = time.perf_counter() - t0
        if html:
            t0 = time.perf_counter()
            report.index = _stage_pose_pages(stage, out_dir, stored, list(read.names), V_poses,
                                             results, progress, downloads=downloads,
                                             shapes=shapes, fps=fps)
            report.timings["html"] = time.perf_counter() - t0
        if shared is None:
            report.files = stage.commit()
    return report, results


def _results_name(target: ObjMesh) -> str:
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
) -> tuple[Report, Report, dict]:
    """``deftransfer run``: correspond and transfer a config's poses in one go.

    ``constraints`` replace the config's ``constraints:`` fields they set (follow,
    fixed, still), or all of them with ``replace_constraints``. ``formats``, ``fps``
    and ``shapes`` (see :func:`run_transfer`) override the config's ``output:`` section.
    """
    config = read_config(config_path)
    if not config.source_poses:
        raise ConfigError(f"{config.path}: source.poses is empty; list the poses to transfer")
    base = Settings.from_mapping(config.settings, f"{config.path}: settings")
    settings = load_settings(settings_file, base=base, **(overrides or {}))
    # Check the poses before the expensive step; commit nothing until all is done.
    source = read_obj(config.source_reference)
    poses = read_poses(config.source_poses, source, _Progress(quiet))
    inputs = [("config", config.path), ("source mesh", config.source_reference),
              ("target mesh", config.target_reference), ("marker file", config.markers_path),
              ("settings file", settings_file),
              *(("pose", p) for p in config.source_poses),
              *(("target pose", p) for p in config.target_poses)]
    with Staging(inputs) as stage:
        # A result that would replace an input (--out in the poses' folder) is refused
        # before the correspondence, not after it (whether other files there may be
        # replaced is checked once the inputs are known to be good).
        _refuse_early(stage, [(Path(out_dir) / f"{name}.obj", lambda path: True)
                              for name in poses.names])
        rep_c, stored = run_correspond(
            source, config.target_reference, config.markers,
            out_dir=out_dir, settings=settings, html=html, quiet=quiet,
            markers_name=f"{config.path}: markers", shared=stage, strict=strict,
        )
        rep_t, results = run_transfer(
            config.source_poses, out_dir=out_dir, correspondence=stored,
            pose_scale=pose_scale if pose_scale is not None else config.pose_scale,
            html=html, quiet=quiet, shared=stage, pose_arrays=poses,
            constraints=merged_constraints(Constraints() if replace_constraints
                                           else config.constraints, constraints),
            formats=formats or config.formats, fps=fps or config.fps,
            shapes=config.shapes if shapes is None else shapes,
        )
        files = stage.commit()
    rep_c.files = [f for f in files if f.name.startswith("correspondence")]
    rep_t.files = [f for f in files if f not in rep_c.files]
    comparison = _compare_with_target_poses(config.target_poses, results, stored)
    return rep_c, rep_t, comparison


def merged_constraints(base: Constraints, override: Constraints | None) -> Constraints:
    """``base`` with the fields ``override`` sets (non-empty follow or fixed, a still tolerance)."""
    if override is None:
        return base
    return Constraints(
        follow=override.follow if len(override.follow) else base.follow,
        fixed=override.fixed if len(override.fixed) else base.fixed,
        still=override.still if override.still is not None else base.still,
    )


def _compare_with_target_poses(
    paths: Sequence[Path], results: np.ndarray, stored: StoredCorrespondence
) -> dict:
    """Per-vertex distance to reference results (e.g. the paper's lion poses), if given."""
    if not paths or len(paths) != len(results):
        return {}
    diag = bbox_diagonal(stored.V_target)
    rms, worst = [], []
    for p, V in zip(paths, results, strict=True):
        try:
            R = read_obj(p).V
        except MeshError:
            return {}
        if R.shape != V.shape:
            return {}
        d = V - R
        d -= d.mean(0)
        e = np.linalg.norm(d, axis=1) / diag * 100
        rms.append(float(np.sqrt((e**2).mean())))
        worst.append(float(e.max()))
    return {"mean_rms_percent": float(np.mean(rms)), "mean_max_percent": float(np.mean(worst)),
            "max_percent": float(np.max(worst))}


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
    V_poses: np.ndarray,
    results: np.ndarray,
    progress: _Progress,
    downloads: Sequence[tuple[str, str]] = (),
    shapes: bool = False,
    fps: float | None = None,
) -> Path:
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
    with progress.bar(len(names) + (not shapes), "writing HTML") as bar:
        if not shapes:  # independent shapes are no sequence to play
            links.append(("Animation of all poses", "animation.html"))
            stage.add(out_dir / "animation.html", web.animation_html(
                F_source=stored.F_source, F_target=stored.F_target, source_frames=V_poses,
                target_frames=results, names=names, fps=fps, frame=frame).encode())
            bar.update()
        for name, Vs, Vt in zip(names, V_poses, results, strict=True):
            page = web.page_name(name)
            stage.add(out_dir / page, web.pose_html(
                V_source=Vs, F_source=stored.F_source, V_target=Vt, F_target=stored.F_target,
                title=name, frame=frame).encode())
            links.append((name, page))
            bar.update()

    def index() -> bytes:
        """Built at commit time, under the folder lock: it links this run's pages and
        what is in the folder, including what other runs wrote meanwhile."""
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
        every = have + earlier + list(downloads)
        if shapes:  # independent shapes: the index mixes them, a weight slider per shape
            page = web.blendshapes_html(
                V_target=stored.V_target, F_target=stored.F_target, shapes=results,
                names=names, title="deftransfer blendshapes", links=every, summary=summary,
                frame=frame)
        else:
            page = web.index_html(title="deftransfer results", links=every, summary=summary)
        return page.encode()

    stage.add(out_dir / "index.html", None, last=index)
    return out_dir / "index.html"

"""The one place that chains the steps, reports progress and writes outputs.

Every command reads and checks all its inputs first, computes, then stages all
its outputs as temporary files and renames them into place together: a failure
leaves no result behind and never destroys an earlier one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from . import __version__
from .correspondence import Correspondence, correspond
from .errors import ConfigError, CorrespondenceError, DeftransferWarning, MeshError
from .geometry import bbox_diagonal
from .io import (
    ObjMesh,
    Staging,
    mesh_from_arrays,
    npz_bytes,
    obj_bytes,
    obj_layout,
    read_config,
    read_markers,
    read_obj,
    read_obj_pose,
    read_yaml_mapping,
    reread_obj,
)
from .settings import POSE_BATCH, Settings
from .transfer import Transfer
from .validate import checked_markers

FORMAT = "deftransfer-correspondence"
FORMAT_VERSION = 1
CORRESPONDENCE_NAME = "correspondence.npz"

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


class _Progress:
    """tqdm bars on stderr for steps that take more than a second (none when quiet)."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet

    def bar(self, total: int, desc: str):
        if self.quiet:  # not even imported: tqdm costs 70 ms of start-up
            return _NoBar()
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, delay=1.0, leave=False, unit="step",
                    dynamic_ncols=True)


class _NoBar:
    """What a tqdm bar offers the pipeline, doing nothing."""

    def __enter__(self) -> _NoBar:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def update(self, n: int = 1) -> None:
        pass


# --------------------------------------------------------------------------------------
# Correspondence files


def correspondence_meta(corr: Correspondence, *, source: ObjMesh, target: ObjMesh) -> dict:
    """What a correspondence file records besides arrays: inputs, settings, statistics."""
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "deftransfer_version": __version__,
        # Absolute, so transfer works from any folder.
        "source_path": os.path.abspath(source.path) if source.path else "",
        "target_path": os.path.abspath(target.path) if target.path else "",
        "target_sha256": target.sha256,
        "source_faces_digest": source.faces_digest,
        "settings": corr.settings.to_dict(),
        "stats": corr.stats,
    }
    return json.loads(json.dumps(meta, sort_keys=True))


def correspondence_bytes(
    corr: Correspondence, *, source: ObjMesh, target: ObjMesh
) -> bytes:
    """The ``.npz`` file of a correspondence (with what ``transfer`` needs and checks)."""
    meta = correspondence_meta(corr, source=source, target=target)
    return npz_bytes(
        meta=np.array(json.dumps(meta, sort_keys=True)),
        V_source=source.V,
        F_source=source.F,
        V_target=target.V,
        F_target=target.F,
        pairs=corr.pairs,
        markers=corr.markers,
        V_source_deformed=corr.V_source_deformed,
        **{f"target_{k}": v for k, v in obj_layout(target).items()},
    )


@dataclasses.dataclass(frozen=True, eq=False)
class StoredCorrespondence:
    """A correspondence file, loaded and checked."""

    path: Path
    meta: dict
    V_source: np.ndarray
    F_source: np.ndarray
    V_target: np.ndarray
    F_target: np.ndarray
    pairs: np.ndarray
    markers: np.ndarray
    V_source_deformed: np.ndarray
    layout: dict = dataclasses.field(default_factory=dict)

    @property
    def settings(self) -> Settings:
        return Settings.from_mapping(self.meta["settings"], f"{self.path}: settings")


def load_correspondence(path: str | os.PathLike) -> StoredCorrespondence:
    """Load a correspondence file written by ``deftransfer correspond``.

    Raises
    ------
    CorrespondenceError
        Missing, truncated or corrupt, or written by another format version.
    """
    path = Path(path)
    if not path.is_file():
        raise CorrespondenceError(
            f"{path}: no correspondence file; run deftransfer correspond first "
            "(or pass --correspondence FILE)"
        )
    names = ("V_source", "F_source", "V_target", "F_target", "pairs", "markers",
             "V_source_deformed")
    try:
        # Our own handle: np.load leaks its file when the archive is corrupt.
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"][()]))
            arrays = {k: z[k] for k in names}
            layout = {k: z[f"target_{k}"] for k in _LAYOUT}
    except Exception as err:  # zipfile, pickle, key and value errors alike: all "corrupt"
        raise CorrespondenceError(
            f"{path}: not a readable correspondence file ({type(err).__name__}: {err}); "
            "it may be truncated: run deftransfer correspond again"
        ) from err
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CorrespondenceError(f"{path}: not a deftransfer correspondence file")
    if meta.get("format_version") != FORMAT_VERSION:
        raise CorrespondenceError(
            f"{path}: written by deftransfer {meta.get('deftransfer_version', '?')} in format "
            f"{meta.get('format_version')!r}; this version reads format {FORMAT_VERSION}: "
            "run deftransfer correspond again"
        )
    _check_stored(path, meta, arrays)
    _check_layout(path, layout, len(arrays["F_target"]))
    return StoredCorrespondence(path=path, meta=meta, layout=layout, **arrays)


_LAYOUT = ("polygon_sizes", "polygon_of_triangle", "corner_vn")


def _check_layout(path: Path, layout: dict, m: int) -> None:
    sizes, poly, corner_vn = (layout[k] for k in _LAYOUT)
    ok = (
        all(a.ndim == 1 and a.dtype.kind == "i" for a in (sizes, poly, corner_vn))
        and len(poly) == m and len(corner_vn) == int(sizes.sum()) and (sizes >= 3).all()
        and int((sizes - 2).sum()) == m and (len(poly) == 0 or 0 <= poly.min())
        and (len(poly) == 0 or poly.max() < len(sizes))
    )
    if not ok:
        raise CorrespondenceError(
            f"{path}: its target layout arrays are inconsistent; the file is damaged: run "
            "deftransfer correspond again"
        )


def _check_stored(path: Path, meta: dict, a: dict) -> None:
    """Shapes, index ranges and metadata types of a loaded correspondence file."""

    def bad(what: str) -> CorrespondenceError:
        return CorrespondenceError(
            f"{path}: {what}; the file is damaged: run deftransfer correspond again"
        )

    for key in ("source_path", "target_path", "target_sha256", "source_faces_digest"):
        if not isinstance(meta.get(key, ""), str):
            raise bad(f"its {key} is not text")
    if not isinstance(meta.get("settings"), dict):
        raise bad("it has no settings")
    for name, dims, kind in (("V_source", 3, "f"), ("V_target", 3, "f"),
                             ("V_source_deformed", 3, "f"), ("F_source", 3, "i"),
                             ("F_target", 3, "i"), ("pairs", 2, "i"), ("markers", 2, "i")):
        x = a[name]
        if x.ndim != 2 or x.shape[1] != dims or x.dtype.kind != kind or len(x) == 0:
            raise bad(f"its {name} array has shape {x.shape} and type {x.dtype}")
    n_s, n_t = len(a["V_source"]), len(a["V_target"])
    if a["V_source_deformed"].shape != a["V_source"].shape:
        raise bad("its deformed source does not fit its source mesh")
    for name, n in (("F_source", n_s), ("F_target", n_t)):
        if a[name].min() < 0 or a[name].max() >= n:
            raise bad(f"its {name} refers to vertices its mesh does not have")
    pairs, markers = a["pairs"], a["markers"]
    if (pairs.min() < 0 or pairs[:, 0].max() >= len(a["F_source"])
            or pairs[:, 1].max() >= len(a["F_target"])):
        raise bad("its triangle pairs refer to triangles the meshes do not have")
    if markers.min() < 0 or markers[:, 0].max() >= n_s or markers[:, 1].max() >= n_t:
        raise bad("its markers refer to vertices the meshes do not have")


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


def read_poses(
    paths: Sequence[Path], reference: ObjMesh, progress: _Progress
) -> np.ndarray:
    """Read and check every pose against the source reference: (P, n, 3)."""
    stems = [Path(p).stem for p in paths]
    seen: dict[str, Path] = {}
    for p, s in zip(paths, stems, strict=True):
        if s in seen:
            raise ConfigError(
                f"{p}: has the same name as {seen[s]}; outputs are named after the pose "
                "files, so rename one"
            )
        seen[s] = Path(p)
    out = np.empty((len(paths), len(reference.V), 3))
    with progress.bar(len(paths), "reading poses") as bar:
        for i, p in enumerate(paths):
            out[i] = read_obj_pose(p, reference)
            bar.update()
    return out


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


def _in_threads(fn, items):
    """``map(fn, items)`` on up to two threads, in order (numpy releases the GIL in
    most of the formatting: 10 camel OBJs take 0.19 s instead of 0.28 s)."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
        yield from pool.map(fn, items)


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


def _obj_header(target: ObjMesh, pose: Path, corr_path: Path) -> str:
    name = target.path.name if target.path else "target"
    return (
        f"deftransfer {__version__}: {name} in the pose of {pose.name}\n"
        f"correspondence: {corr_path.name}; only vertex positions (and normals) differ "
        "from the target file"
    )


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
) -> tuple[Report, StoredCorrespondence]:
    """``deftransfer correspond``: write ``out_dir/correspondence.npz`` (and its page).

    With ``shared``, outputs are staged there and committed by the caller.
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
    M = checked_markers(M, n_source=len(source.V), n_target=len(target.V), where=where)
    report.timings["load"] = time.perf_counter() - t0
    settings = settings or Settings()

    t0 = time.perf_counter()
    with progress.bar(len(settings.w_closest), "correspondence") as bar:
        corr = correspond(
            V_source=source.V, F_source=source.F, V_target=target.V, F_target=target.F,
            markers=M, settings=settings, progress=lambda done, total, msg: bar.update(),
            names=(str(source.path or "source"), str(target.path or "target")),
        )
    report.timings["correspondence"] = time.perf_counter() - t0
    report.timings.update(corr.timings)
    report.counts.update(
        pairs=len(corr.pairs),
        target_unmatched=corr.stats["target_triangles"] - corr.stats["target_triangles_matched"],
        target_triangles=corr.stats["target_triangles"],
        markers=len(corr.markers),
    )
    data = correspondence_bytes(corr, source=source, target=target)
    stored = StoredCorrespondence(
        path=out_dir / CORRESPONDENCE_NAME,
        meta=correspondence_meta(corr, source=source, target=target),
        V_source=source.V, F_source=source.F, V_target=target.V, F_target=target.F,
        pairs=corr.pairs, markers=corr.markers, V_source_deformed=corr.V_source_deformed,
        layout=obj_layout(target),
    )
    with contextlib.ExitStack() as stack:
        stage = shared if shared is not None else stack.enter_context(Staging())
        stage.add(out_dir / CORRESPONDENCE_NAME, data)
        if html:
            t0 = time.perf_counter()
            _stage_correspondence_page(stage, out_dir, stored)
            report.timings["html"] = time.perf_counter() - t0
        if shared is None:
            report.files = stage.commit()
    return report, stored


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
    pose_arrays: np.ndarray | None = None,
) -> tuple[Report, np.ndarray]:
    """``deftransfer transfer``: write ``out_dir/<pose>.obj`` for every pose (and pages).

    With ``shared``, outputs are staged there and committed by the caller;
    ``pose_arrays`` are the poses already read (and checked) by the caller.
    """
    progress = _Progress(quiet)
    out_dir = Path(out_dir)
    report = Report(out_dir=out_dir)
    if not poses:
        raise ConfigError("no poses given; pass --poses FILE [FILE ...]")
    t0 = time.perf_counter()
    if isinstance(correspondence, StoredCorrespondence):
        stored = correspondence
    else:
        stored = load_correspondence(correspondence or out_dir / CORRESPONDENCE_NAME)
    target = _target_mesh(stored)
    source = _source_reference(stored)
    pose_paths = [Path(os.path.abspath(p)) for p in poses]
    V_poses = read_poses(pose_paths, source, progress) if pose_arrays is None else pose_arrays
    V_poses, scale = _scaled_poses(V_poses, source, pose_scale, str(pose_paths[0].parent))
    report.timings["load"] = time.perf_counter() - t0
    report.counts["pose_scale"] = scale

    t0 = time.perf_counter()
    backend = solver or stored.settings.solver
    solver_ = Transfer(
        V_source=stored.V_source, F_source=stored.F_source, V_target=target.V,
        F_target=target.F, pairs=stored.pairs, markers=stored.markers, solver=backend,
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
    report.counts.update(poses=len(V_poses), backend=solver_.backend)

    corr_path = stored.path
    with contextlib.ExitStack() as stack:
        stage = shared if shared is not None else stack.enter_context(Staging())
        t0 = time.perf_counter()
        with progress.bar(len(V_poses), "writing OBJ") as bar:
            texts = _in_threads(
                lambda item: obj_bytes(target, item[1], _obj_header(target, item[0], corr_path)),
                zip(pose_paths, results, strict=True),
            )
            for path, text in zip(pose_paths, texts, strict=True):
                stage.add(out_dir / f"{path.stem}.obj", text)
                bar.update()
        report.timings["write"] = time.perf_counter() - t0
        if html:
            t0 = time.perf_counter()
            report.index = _stage_pose_pages(stage, out_dir, stored, pose_paths, V_poses,
                                             results, progress)
            report.timings["html"] = time.perf_counter() - t0
        if shared is None:
            report.files = stage.commit()
    return report, results


def run_config(
    config_path: str | os.PathLike,
    *,
    out_dir: str | os.PathLike,
    settings_file: str | os.PathLike | None = None,
    overrides: dict | None = None,
    pose_scale: float | str | None = None,
    html: bool = True,
    quiet: bool = True,
) -> tuple[Report, Report, dict]:
    """``deftransfer run``: correspond and transfer a config's poses in one go."""
    config = read_config(config_path)
    if not config.source_poses:
        raise ConfigError(f"{config.path}: source.poses is empty; list the poses to transfer")
    base = Settings.from_mapping(config.settings, f"{config.path}: settings")
    settings = load_settings(settings_file, base=base, **(overrides or {}))
    # Check the poses before the expensive step; commit nothing until all is done.
    source = read_obj(config.source_reference)
    poses = read_poses(config.source_poses, source, _Progress(quiet))
    with Staging() as stage:
        rep_c, stored = run_correspond(
            source, config.target_reference, config.markers,
            out_dir=out_dir, settings=settings, html=html, quiet=quiet,
            markers_name=f"{config.path}: markers", shared=stage,
        )
        rep_t, results = run_transfer(
            config.source_poses, out_dir=out_dir, correspondence=stored,
            pose_scale=pose_scale if pose_scale is not None else config.pose_scale,
            html=html, quiet=quiet, shared=stage, pose_arrays=poses,
        )
        files = stage.commit()
    rep_c.files = [f for f in files if f.name.startswith("correspondence")]
    rep_t.files = [f for f in files if f not in rep_c.files]
    comparison = _compare_with_target_poses(config.target_poses, results, stored)
    return rep_c, rep_t, comparison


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
# HTML pages (the viewer turns arrays into pages; this decides which and where)


def _stage_correspondence_page(stage: Staging, out_dir: Path, stored: StoredCorrespondence):
    from . import viewer

    stage.add(out_dir / "plotly.min.js", None, writer=viewer.write_plotly_js)
    html = viewer.correspondence_html(
        V_source_deformed=stored.V_source_deformed, F_source=stored.F_source,
        V_target=stored.V_target, F_target=stored.F_target, pairs=stored.pairs,
        markers=stored.markers,
    )
    stage.add(out_dir / "correspondence.html", html.encode())


#: Pages of the results site; a pose with one of these names gets "<name>-pose.html".
_SITE_PAGES = frozenset({"index", "correspondence", "animation", "reference"})


def _stage_pose_pages(
    stage: Staging,
    out_dir: Path,
    stored: StoredCorrespondence,
    pose_paths: Sequence[Path],
    V_poses: np.ndarray,
    results: np.ndarray,
    progress: _Progress,
) -> Path:
    from . import viewer

    stage.add(out_dir / "plotly.min.js", None, writer=viewer.write_plotly_js)
    links = [("Reference pair", "reference.html")]
    stage.add(out_dir / "reference.html", viewer.pose_html(
        V_source=stored.V_source, F_source=stored.F_source, V_target=stored.V_target,
        F_target=stored.F_target, title="Reference pair", markers=stored.markers).encode())
    if (out_dir / "correspondence.html").exists() or stage.has(out_dir / "correspondence.html"):
        links.append(("Correspondence", "correspondence.html"))
    links.append(("Animation of all poses", "animation.html"))
    names = [p.stem for p in pose_paths]
    with progress.bar(len(names) + 1, "writing HTML") as bar:
        stage.add(out_dir / "animation.html", viewer.animation_html(
            F_source=stored.F_source, F_target=stored.F_target, source_frames=V_poses,
            target_frames=results, names=names).encode())
        bar.update()
        for name, Vs, Vt in zip(names, V_poses, results, strict=True):
            page = f"{name}-pose.html" if name in _SITE_PAGES else f"{name}.html"
            stage.add(out_dir / page, viewer.pose_html(
                V_source=Vs, F_source=stored.F_source, V_target=Vt, F_target=stored.F_target,
                title=name).encode())
            links.append((name, page))
            bar.update()
    # Poses an earlier transfer wrote into this folder keep their links.
    earlier = []
    for obj in sorted(out_dir.glob("*.obj")):
        if obj.stem in names:
            continue
        page = f"{obj.stem}-pose.html" if obj.stem in _SITE_PAGES else f"{obj.stem}.html"
        if (out_dir / page).is_file():
            earlier.append((f"{obj.stem} (earlier transfer)", page))
    links += earlier
    summary = (f"{len(names)} poses transferred; target {len(stored.V_target)} vertices, "
               f"{len(stored.F_target)} triangles")
    if earlier:
        summary += f"; {len(earlier)} poses from earlier transfers into this folder"
    index = out_dir / "index.html"
    stage.add(index, viewer.index_html(title="deftransfer results", links=links,
                                       summary=summary).encode())
    return index

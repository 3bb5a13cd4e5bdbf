"""``deftransfer transfer``: the target in every source pose, on files or arrays."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import ConfigError, CorrespondenceError, MeshError, PoseError
from ..io import (
    CORRESPONDENCE_NAME,
    Frames,
    Mesh,
    StoredCorrespondence,
    load_correspondence,
    mesh_from_arrays,
    output_formats,
    pose_format,
    read_rename,
    reread_mesh,
)
from ..output import Staging
from ..output.commit import refuse_early
from ..output.replace_rules import Replaces, result_for
from ..poses import SourcePoses, read_poses, scaled_poses
from ..progress import Progress
from ..rename import RENAME_RULES, renamed_shapes
from ..settings import DEFAULT_FPS, POSE_BATCH, Constraints, OutputOptions, TransferOptions
from ..transfer import Transfer
from .pages import stage_pose_pages
from .report import Report, finish_interrupted, slow_factorisation_notes, timed
from .streaming import KeptPoses, Within, opened_sinks, posed_header, staging, streamed


def run_transfer(
    poses: Sequence[str | os.PathLike],
    *,
    out_dir: str | os.PathLike,
    correspondence: str | os.PathLike | StoredCorrespondence | None = None,
    options: TransferOptions | None = None,
    constraints: Constraints | None = None,
    output: OutputOptions | None = None,
    quiet: bool = True,
    within: Within | None = None,
) -> tuple[Report, np.ndarray | None]:
    """``deftransfer transfer``: write ``out_dir/<pose>.obj`` for every pose (and pages).

    ``output`` (:class:`~deftransfer.settings.OutputOptions`): the result formats
    (default OBJ; ``glb``, ``pc2``, ``mdd`` and ``npz`` write one file for all poses,
    named after the target), the frame rate, shapes (blendshapes: no animation, a page
    with a weight slider per shape) rather than frames, the pages (at most
    :data:`~deftransfer.settings.PAGE_FRAMES` poses shown). ``options`` scale the poses
    and override the correspondence's solver and pair weight. Without ``poses``, a glb
    source reference's morph targets (shape keys) are the poses, as shapes.

    The poses are streamed (:class:`Within`), so memory does not grow with their number;
    the results are returned, (P, n, 3), with ``within.keep_results`` (else None).
    """
    output, within = output or OutputOptions(), within or Within()
    if within.clip is not None and output.html:
        raise ValueError("run_transfer: the pages are made for a folder of one result; "
                         "pass OutputOptions(html=False) with a clip")
    progress, out_dir = Progress(quiet), Path(out_dir)
    obj_dir = out_dir if within.clip is None else out_dir / within.clip
    report = Report(out_dir=out_dir)
    if within.stage is None:  # else the caller has (before the correspondence is read)
        report.notes += finish_interrupted(out_dir, *_folder_of(correspondence), obj_dir)
    writers = output_formats(output.formats)
    with timed(report, "load"):
        got = _read_inputs(poses, correspondence, out_dir, within, progress, report,
                           rename=output.rename)
        output = dataclasses.replace(output, shapes=output.shapes or got.shapes)
        if any(fmt.name == "obj" for fmt in writers):  # before the expensive steps
            refuse_early(within.stage or Staging(got.inputs),
                         [(obj_dir / f"{pose}.obj", got.obj_replaces) for pose in got.read.names])
    V_poses, solver_ = _scaled_and_factorised(
        got.stored, got.target, got.source, got.read.V, where=str(got.pose_paths[0].parent),
        options=options or TransferOptions(), constraints=constraints, shapes=output.shapes,
        progress=progress, report=report)
    header = posed_header(got.target, got.read, got.stored.path,
                          fps=None if output.shapes else (output.fps or DEFAULT_FPS),
                          name=within.clip)
    kept = KeptPoses(len(got.read.names), shown=output.html, keep_results=within.keep_results,
                compare_with=within.compare_with, V_target=got.stored.V_target)
    with staging(within.stage, got.inputs, report) as stage:
        sinks = opened_sinks(stage, out_dir, writers, header, got.obj_replaces, obj_dir=obj_dir,
                             link_materials=output.link_materials)
        downloads = streamed(solver_, V_poses, header, sinks, kept, batch=within.batch,
                             progress=progress, report=report)
        if output.html:
            with timed(report, "html"):
                report.index = stage_pose_pages(stage, out_dir, got.stored, list(got.read.names),
                                                kept, progress, downloads=downloads,
                                                shapes=output.shapes, fps=output.fps)
    report.comparison = kept.comparison()
    return report, kept.results


def _folder_of(correspondence: str | os.PathLike | StoredCorrespondence | None) -> list[Path]:
    """The folder of a correspondence file given (none for a default or a loaded one)."""
    return [Path(correspondence).parent] if isinstance(correspondence,
                                                       (str, os.PathLike)) else []


@dataclasses.dataclass(frozen=True)
class _Inputs:
    """What a transfer reads before it computes (see :func:`_read_inputs`)."""

    stored: StoredCorrespondence
    target: Mesh
    source: Mesh
    pose_paths: list[Path]
    read: SourcePoses
    inputs: list[tuple[str, str | os.PathLike | None]]  # no output may replace one
    obj_replaces: Replaces
    shapes: bool  # the poses are the source's morph targets: shapes


def _read_inputs(poses: Sequence[str | os.PathLike],
                 correspondence: str | os.PathLike | StoredCorrespondence | None,
                 out_dir: Path, within: Within, progress: Progress, report: Report, *,
                 rename: str | os.PathLike | None = None) -> _Inputs:
    """The correspondence, the meshes and the poses (without ``poses``, a glb source
    reference's morph targets, as shapes: ``report`` notes it), renamed by ``rename``
    before anything is written (a bad mapping writes nothing)."""
    stored = _given_correspondence(correspondence, out_dir)
    shapes = not poses
    if shapes:
        poses = source_shape_keys(Path(stored.meta.get("source_path") or ""))
        report.notes.append(shape_keys_note(poses[0]))
    target, source = _target_mesh(stored), _source_reference(stored)
    pose_paths = [Path(os.path.abspath(p)) for p in poses]
    read = within.poses or read_poses(pose_paths, source, progress)
    if rename is not None:
        read = renamed_poses(read, rename)
    return _Inputs(stored=stored, target=target, source=source, pose_paths=pose_paths,
                   read=read, inputs=_transfer_inputs(correspondence, stored, target, pose_paths),
                   obj_replaces=result_for(target.path), shapes=shapes)


def renamed_poses(read: SourcePoses, rename: str | os.PathLike) -> SourcePoses:
    """The poses with their names renamed: by a rule of
    :data:`deftransfer.rename.RENAME_RULES` (``arkit``, ``ict``), or by a rename file
    (:func:`deftransfer.io.read_rename`)."""
    if str(rename) in RENAME_RULES:
        return dataclasses.replace(read, names=renamed_shapes(read.names, str(rename)))
    names = renamed_shapes(read.names, read_rename(rename), where=str(rename))
    return dataclasses.replace(read, names=names)


def transfer_arrays(
    stored: StoredCorrespondence,
    V_poses: np.ndarray,
    *,
    shapes: bool = False,
    options: TransferOptions | None = None,
    constraints: Constraints | None = None,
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
        stored, target, source, V, where=where, options=options or TransferOptions(),
        constraints=constraints, shapes=shapes, progress=Progress(quiet), report=report)
    results = np.empty((len(V_poses), len(target.V), 3))
    with timed(report, "transfer"):
        for i in range(0, len(V_poses), POSE_BATCH):
            results[i : i + POSE_BATCH] = solver_.transfer_many(V_poses[i : i + POSE_BATCH])
    report.counts.update(poses=len(V_poses), factorisations=solver_.factorisations)
    return report, results


def _scaled_and_factorised(  # 10 parameters: the meshes and poses, then how (options)
    stored: StoredCorrespondence, target: Mesh, source: Mesh, V: np.ndarray | Frames, *,
    where: str, options: TransferOptions, constraints: Constraints | None, shapes: bool,
    progress: Progress, report: Report,
) -> tuple[np.ndarray | Frames, Transfer]:
    """The poses at the source's size (lazy frames stay lazy) and the factorised
    transfer onto ``target`` (``still`` on for shapes)."""
    with timed(report, "load"):
        V_poses, scale = scaled_poses(V, source, options.pose_scale, where)
    if shapes:
        constraints = (Constraints() if constraints is None else constraints).for_shapes()
    report.counts["pose_scale"] = scale
    return V_poses, _factorised(stored, target, constraints=constraints, options=options,
                                progress=progress, report=report)


def _factorised(
    stored: StoredCorrespondence, target: Mesh, *, constraints: Constraints | None,
    options: TransferOptions, progress: Progress, report: Report,
) -> Transfer:
    """The transfer of the correspondence onto ``target``, factorised once (its timing
    and counts go into ``report``)."""
    backend = options.solver or stored.settings.solver
    weighting = options.pair_weight or stored.settings.pair_weight
    with (timed(report, "factorisation"),
          progress.step(f"factorising ({len(target.V)} vertices)")):
        solver_ = Transfer(
            V_source=stored.V_source, F_source=stored.F_source, V_target=target.V,
            F_target=target.F, pairs=stored.pairs, markers=stored.markers,
            similarity=stored.similarity, constraints=constraints, solver=backend,
            pair_weight=weighting, target_parts=target.parts,
        )
    report.counts.update(backend=solver_.backend, pair_weight=weighting)
    report.notes += slow_factorisation_notes(report.timings["factorisation"], solver_.backend)
    return solver_


def source_shape_keys(source: Path, where: str = "no poses given") -> list[Path]:
    """The source reference as the pose file, when it holds shape keys (glb morph
    targets, USD or FBX blend shapes).

    Raises
    ------
    ConfigError
        The source reference is of a format without shape keys (OBJ).
    """
    if source.name and pose_format(source).shape_keys:
        return [source]
    raise ConfigError(f"{where}; give the source poses to transfer (without poses, only a "
                      "glb, USD or FBX source reference's shape keys can be the poses)",
                      parameter="poses")


def shape_keys_note(source: Path) -> str:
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

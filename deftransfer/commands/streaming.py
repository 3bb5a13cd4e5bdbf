"""What the commands that transfer poses share below them: where they stage their
outputs, and the streaming loop that transfers and writes the poses a batch at a time.

Every command stages all its outputs as temporary files and renames them into place
together (:mod:`deftransfer.output.commit`): a failure leaves no result behind and never
destroys an earlier one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import filecmp
import os
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from .. import __version__
from ..contacts import contact_notes
from ..diagnostics.marker_checks import REVIEW_COMMAND
from ..errors import MeshError
from ..geometry import bbox_diagonal
from ..io import (
    CORRESPONDENCE_NAME,
    Format,
    Frames,
    Mesh,
    PoseHeader,
    Sink,
    opener,
    read_mesh,
    result_header,
    with_materials_for,
    with_mtllib_renamed,
)
from ..io.mtl import LibraryCopy, copied_library, library_copy
from ..io.obj import ObjExtra
from ..output import StagedFile, Staging
from ..output.replace_rules import Replaces, format_result_for
from ..poses import SourcePoses, evenly_spaced
from ..progress import Progress
from ..rigid import piece_notes
from ..settings import PAGE_FRAMES, POSE_BATCH
from ..transfer import Transfer
from .report import Report, timed


@dataclasses.dataclass(frozen=True)
class Within:
    """A command run as one step of a larger one (``run``, ``batch``), and how a transfer
    streams; the defaults are a command on its own.

    Attributes
    ----------
    stage : Staging, optional
        The caller's staging: outputs are staged there and committed by the caller,
        which has finished what a killed run left in the folders (:func:`finish_interrupted`).
    poses : SourcePoses, optional
        The source poses, already read and checked by the caller.
    clip : str, optional
        The results are one clip among several in ``out_dir`` (the layout of
        ``deftransfer batch``): the one-file formats are written as
        ``out_dir/<clip>.<suffix>`` and the OBJs into ``out_dir/<clip>/``; such a run
        makes no pages.
    keep_results : bool
        Return every result, as a (P, n, 3) array (else None: memory does not grow with
        the number of poses).
    compare_with : sequence of Path
        Reference results, one per pose: they give ``report.comparison``.
    batch : int
        Poses read, transferred and written at a time.
    review : str
        The command that shows the markers on both meshes, which the marker checks'
        messages suggest (the template's own under ``deftransfer arkit``).
    """

    stage: Staging | None = None
    poses: SourcePoses | None = None
    clip: str | None = None
    keep_results: bool = True
    compare_with: Sequence[Path] = ()
    batch: int = POSE_BATCH
    review: str = REVIEW_COMMAND


@contextlib.contextmanager
def staging(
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


def _obj_header(target: Mesh, pose: str, corr_path: Path) -> str:
    return result_header(target=target.path, pose=pose, correspondence=corr_path.name,
                         version=__version__)


class KeptPoses:
    """What a streamed transfer keeps of its poses: the evenly spaced sample the pages
    show (:func:`page_sample`), every result with ``keep_results``, and the distances
    to reference results (``compare_with``), summed as the results come."""

    def __init__(self, count: int, *, shown: bool, keep_results: bool,
                 compare_with: Sequence[Path], V_target: np.ndarray) -> None:
        self.count = count
        self.limit = PAGE_FRAMES  # the most poses the pages show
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


def posed_header(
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


def opened_sinks(stage: Staging, out_dir: Path, writers: Sequence[Format], header: PoseHeader,
                 obj_replaces: Replaces, *, obj_dir: Path | None = None,
                 link_materials: bool = False) -> list[tuple[Format, Sink]]:
    """A streaming writer per format, writing into files staged in ``stage`` (the OBJs
    in ``obj_dir``, default ``out_dir``, with the target's materials copied beside them,
    or linked with ``link_materials``); one that fails to open aborts those before it."""
    sinks = []
    obj_dir = obj_dir or out_dir
    with contextlib.ExitStack() as failed:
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
            failed.callback(sinks[-1][1].abort)
        failed.pop_all()
    return sinks


def _with_copied_materials(stage: Staging, mesh: Mesh, obj_dir: Path) -> Mesh:
    """``mesh`` with its material libraries (and the textures they name) copied into
    ``obj_dir``, staged in ``stage``, when that is not the target's own folder; its
    ``mtllib`` lines name the copies. A copy replaces only a copy deftransfer made (or
    a texture file of the same bytes)."""
    if mesh.path is None or not isinstance(mesh.extra, ObjExtra):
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

    def ours(path: Path, source: Path) -> bool:
        """A texture a copied library there names, or one of the same bytes."""
        if copied_library(mtl) and os.path.normcase(os.path.abspath(path)) in named:
            return True
        return filecmp.cmp(path, source, shallow=False)

    stage.add(mtl, library.data, replaces=copied_library)
    for name, source in dict(library.textures).items():
        target = obj_dir / name
        if target.exists() and os.path.samefile(target, source):
            continue  # the texture itself (results in its folder): nothing to copy
        with stage.open(target, replaces=lambda p, s=source: ours(p, s)) as fh, \
                open(source, "rb") as src:
            shutil.copyfileobj(src, fh, 1 << 22)


def streamed(solver_: Transfer, V_poses: np.ndarray | Frames, header: PoseHeader,
              sinks: list[tuple[Format, Sink]], kept: KeptPoses, *, batch: int, progress: Progress,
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
                with timed(report, "load"):
                    V = np.asarray(V_poses[i : i + batch], np.float64)
                with timed(report, "transfer"):
                    R = solver_.transfer_many(V)
                with timed(report, "write"):
                    for _, sink in sinks:
                        sink.write(R, header.names[i : i + batch], comments[i : i + batch])
                kept.add(i, V, R)
                bar.update(len(V))
        # after the poses: their still vertices may need factorisations of their own
        report.counts.update(poses=P, factorisations=solver_.factorisations)
        report.notes += piece_notes(solver_.piece_reports[-P:], header.names)
        report.notes += contact_notes(solver_.contact_reports[-P:], header.names)
        downloads = []
        with timed(report, "write"):
            for fmt, sink in sinks:
                for name, size in sink.close():
                    if fmt.name != "obj":
                        downloads.append((f"{name} ({size / 1e6:.2f} MB)", name))
        failed.pop_all()  # every sink closed
    return downloads


def _results_name(target: Mesh) -> str:
    """File name (no suffix) of the one-file formats: the target's, or "poses" (made safe
    as a link of the index, as page names are)."""
    from ..web import page_name

    stem = target.path.stem if target.path else "poses"
    stem = f"{stem}-poses" if stem == Path(CORRESPONDENCE_NAME).stem else stem
    return page_name(stem)[: -len(".html")]

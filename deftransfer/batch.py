"""``deftransfer batch``: every clip of a manifest onto every target, as tasks on Dask.

The task graph has one correspondence task per target, which writes
``OUT/<target>/correspondence.npz``, and one transfer task per (target, clip),
which depends on it and writes ``OUT/<target>/<clip>.<suffix>`` (OBJs in
``OUT/<target>/<clip>/``): the same pipeline functions as ``deftransfer
correspond`` and ``transfer``, with the same staged commit, so the results are
the ones those commands write. Tasks get paths and small settings and return
small :class:`Outcome` summaries: workers read the meshes themselves, and no mesh
travels through the scheduler (a shared file system, the same paths everywhere).

Each finished result gets a record (:func:`batch_record_bytes`); a rerun
skips a result whose record is current (same job, files as recorded, no input
newer), and ``force`` redoes everything. A worker that dies mid-task is replaced
and its task run again elsewhere (Dask's ``allowed-failures``, 3 by default): the
staged commit leaves the folders whole, and the next commit into a folder
finishes one that a dead worker had decided.

Dask (``dask.distributed``) is imported only when a batch runs, so this module
imports without it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import time
import traceback
import uuid
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .errors import ConfigError, DeftransferError, DeftransferWarning, caught_warnings
from .io import CORRESPONDENCE_NAME
from .io.manifest import Manifest, read_manifest
from .output import Staging
from .progress import Progress
from .settings import Constraints, Settings

#: The line that says how to get Dask.
INSTALL_HINT = 'pip install "deftransfer[batch]"'

#: Seconds to wait for a scheduler given by its address.
CONNECT_TIMEOUT = 10.0

#: What a correspondence's row says in place of a clip.
CORRESPONDENCE_ROW = Path(CORRESPONDENCE_NAME).stem


@dataclasses.dataclass(frozen=True, eq=False)
class CorrespondenceJob:
    """The correspondence of one target: paths and settings only."""

    target: str
    source: Path
    reference: Path
    markers: np.ndarray
    markers_path: Path | None
    markers_name: str  # what messages call listed markers
    settings: Settings
    folder: Path  # OUT/<target>
    manifest: Path

    def description(self) -> dict:
        return {"kind": "correspondence", "source": str(self.source),
                "target": str(self.reference), "markers": self.markers.tolist(),
                "settings": self.settings.to_dict()}

    def inputs(self) -> list[Path]:
        return [self.source, self.reference, *([self.markers_path] if self.markers_path else [])]


@dataclasses.dataclass(frozen=True, eq=False)
class TransferJob:
    """The transfer of one clip onto one target: paths and settings only."""

    target: str
    clip: str
    poses: tuple[Path, ...]
    folder: Path  # OUT/<target>
    pose_scale: float | str | None
    fps: float | None
    formats: tuple[str, ...] | None
    shapes: bool
    constraints: Constraints
    manifest: Path

    @property
    def correspondence(self) -> Path:
        return self.folder / CORRESPONDENCE_NAME

    def description(self) -> dict:
        return {"kind": "transfer", "poses": [str(p) for p in self.poses],
                "correspondence": str(self.correspondence), "pose_scale": self.pose_scale,
                "fps": self.fps, "formats": self.formats, "shapes": self.shapes,
                "constraints": self.constraints.to_dict()}

    def inputs(self) -> list[Path]:
        return [*self.poses, self.correspondence]


@dataclasses.dataclass(frozen=True)
class Outcome:
    """What a task did (a row of the summary): small, it comes back from a worker."""

    target: str
    clip: str  # CORRESPONDENCE_ROW for a target's correspondence
    status: str  # "done", "up to date", "failed", "not run"
    frames: int = 0
    seconds: float = 0.0
    error: str = ""
    notes: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()
    #: The traceback of an error that is no DeftransferError (a bug, or Dask's KilledWorker).
    traceback: str = ""

    @property
    def failed(self) -> bool:
        return self.status in ("failed", "not run")


@dataclasses.dataclass
class BatchReport:
    """A batch's rows (the correspondences first, then every (target, clip)), and notes."""

    out_dir: Path
    rows: list[Outcome]
    seconds: float
    workers: int  # 0: nothing to do, no cluster was used
    notes: list[str] = dataclasses.field(default_factory=list)

    @property
    def failed(self) -> list[Outcome]:
        return [row for row in self.rows if row.failed]


def batch_jobs(manifest: Manifest, out_dir: str | os.PathLike
               ) -> tuple[list[CorrespondenceJob], list[TransferJob]]:
    """The manifest's jobs: a correspondence per target, a transfer per (target, clip)."""
    out = Path(os.path.abspath(out_dir))
    corr, transfers = [], []
    for target in manifest.targets:
        folder = out / target.name
        corr.append(CorrespondenceJob(
            target=target.name, source=manifest.source_reference, reference=target.reference,
            markers=target.markers, markers_path=target.markers_path,
            markers_name=f"{target.where}: markers", settings=target.settings, folder=folder,
            manifest=manifest.path))
        for clip in manifest.clips:
            transfers.append(TransferJob(
                target=target.name, clip=clip.name, poses=clip.poses, folder=folder,
                pose_scale=clip.pose_scale, fps=clip.fps or manifest.fps,
                formats=manifest.formats, shapes=manifest.shapes,
                constraints=target.constraints, manifest=manifest.path))
    return corr, transfers


def current_record(job: CorrespondenceJob | TransferJob) -> dict | None:
    """The record of the job's result if that result is finished and current (the record
    names the same job, its files are there with the recorded sizes, and no input is
    newer than the record), else None."""
    name = job.clip if isinstance(job, TransferJob) else CORRESPONDENCE_ROW
    path = record_path(job.folder, name)
    record = read_batch_record(path)
    if record is None or record["job"] != comparable(job.description()):
        return None
    try:
        made = path.stat().st_mtime_ns
        if any((job.folder / f).stat().st_size != size for f, size in record["files"].items()):
            return None
        return record if all(p.stat().st_mtime_ns <= made for p in job.inputs()) else None
    except OSError:  # a file gone: redo it (a missing input is then reported by the task)
        return None


# --------------------------------------------------------------------------------------
# Records
#
# The record a batch commits beside each result it finishes: what made it, what it is.
#
# ``OUT/<target>/<clip>.batch.json`` (and ``correspondence.batch.json`` for the
# target's correspondence) is JSON: the job that made the result (its input files
# and settings), the result's files with their sizes, and its number of frames. It
# is committed (:mod:`deftransfer.output.commit`) in the result's own commit, renamed
# into place after every file of it, so a record means a finished result: a run
# stopped at any point leaves no record for what it did not finish, or the record of
# the earlier, finished result (and a commit that dies half done is finished, record
# last, by the next command on the folder). ``deftransfer batch`` skips a result whose record names
# the same job and whose files are still there, with the recorded sizes, when no
# input is newer than the record.

#: The record of ``name``'s result in a target's folder is ``<name>`` + this.
RECORD_SUFFIX = ".batch.json"
_KIND = "deftransfer batch record"


def record_path(folder: str | os.PathLike, name: str) -> Path:
    """Where the record of the result ``name`` (a clip, or "correspondence") lives."""
    return Path(folder) / f"{name}{RECORD_SUFFIX}"


def comparable(job: Mapping[str, Any]) -> dict[str, Any]:
    """``job`` as a record holds it once read back (tuples as lists, paths as text), so
    that a job and a record's can be compared with ``==``."""
    return json.loads(json.dumps(job, default=str))


def batch_record_bytes(*, job: Mapping[str, Any], files: Mapping[str, int],
                       frames: int) -> bytes:
    """The record of a finished result: ``job`` (JSON-able), ``files`` (name relative to
    the record's folder -> size in bytes) and its number of ``frames``."""
    record = {"kind": _KIND, "version": __version__, "job": comparable(job),
              "files": dict(files), "frames": int(frames)}
    # "kind" first: it says "deftransfer" near the start, so a rerun may replace it
    return (json.dumps(record, indent=1) + "\n").encode()


def read_batch_record(path: str | os.PathLike) -> dict[str, Any] | None:
    """The record at ``path``, or None if there is none or it is not one (damaged,
    another file): then the result counts as not done."""
    try:
        record = json.loads(Path(path).read_bytes())
    except (OSError, ValueError):
        return None
    if (not isinstance(record, dict) or record.get("kind") != _KIND
            or not isinstance(record.get("job"), dict)
            or not isinstance(record.get("files"), dict)):
        return None
    return record


# --------------------------------------------------------------------------------------
# Tasks (run on the workers)


def _stage_record(stage: Staging, folder: Path, name: str, job: dict, frames: int) -> None:
    """Stage the record of the result whose files ``stage`` holds, in the same commit,
    renamed after every one of them (a record in place means its files are)."""
    sizes = {f.relative_to(folder).as_posix(): size for f, size in stage.sizes().items()}
    record = batch_record_bytes(job=job, files=sizes, frames=frames)
    stage.add(record_path(folder, name), None, last=lambda: record)


def correspondence_task(job: CorrespondenceJob) -> Outcome:
    """Compute and commit a target's correspondence (a worker's task)."""
    from .commands import Within, run_correspond

    def run(stage: Staging):
        report, _ = run_correspond(
            job.source, job.reference, job.markers_path if job.markers_path else job.markers,
            out_dir=job.folder, settings=job.settings, html=False, quiet=True,
            markers_name=job.markers_name, within=Within(stage=stage))
        return report, 0

    return _committed(job, CORRESPONDENCE_ROW, run)


def transfer_task(job: TransferJob, correspondence: Outcome) -> Outcome:
    """Transfer a clip onto a target and commit the results (a worker's task), once the
    target's correspondence is there (``correspondence``: its task's outcome)."""
    from .commands import Within, run_transfer
    from .settings import OutputOptions, TransferOptions

    if correspondence.failed:
        return Outcome(target=job.target, clip=job.clip, status="not run",
                       error="its target's correspondence failed")

    def run(stage: Staging):
        report, _ = run_transfer(
            job.poses, out_dir=job.folder, correspondence=job.correspondence,
            options=TransferOptions(pose_scale=job.pose_scale), constraints=job.constraints,
            output=OutputOptions(formats=job.formats, fps=job.fps, shapes=job.shapes,
                                 html=False),
            quiet=True, within=Within(stage=stage, clip=job.clip, keep_results=False))
        return report, int(report.counts["poses"])

    return _committed(job, job.clip, run)


def _committed(job: CorrespondenceJob | TransferJob, row: str, run) -> Outcome:
    """Finish what a killed run left in the job's folders, run a pipeline command into
    one staging (``run(stage) -> (report, frames)``), commit its files and their record
    together; the outcome says how it went, with the command's warnings and notes."""
    from .commands import finish_interrupted

    t0 = time.perf_counter()
    frames, failed, notes = 0, "", ()
    with caught_warnings() as caught:
        try:
            # (again here: a worker that died in this folder's commit left it to its retry)
            finished = finish_interrupted(job.folder, *(
                [job.folder / job.clip] if isinstance(job, TransferJob) else []))
            with Staging([("manifest", job.manifest)]) as stage:
                report, frames = run(stage)
                _stage_record(stage, job.folder, row, job.description(), frames)
                stage.commit()
            notes = (*finished, *report.notes)
        except DeftransferError as err:
            failed, frames = str(err), 0
    return Outcome(target=job.target, clip=row, status="failed" if failed else "done",
                   frames=frames, seconds=time.perf_counter() - t0, error=failed,
                   notes=notes, warnings=tuple(caught))


# --------------------------------------------------------------------------------------
# The client


@contextlib.contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None) -> Iterator:
    """A ``distributed.Client``: of the cluster at ``scheduler`` (``tcp://host:8786``), or
    of a local cluster of ``workers`` processes (default: one per core), one thread each.

    Raises
    ------
    ConfigError
        Dask is not installed, or the scheduler cannot be reached.
    """
    try:
        import distributed
    except ImportError as err:
        raise ConfigError(f"deftransfer batch needs Dask (dask.distributed): {INSTALL_HINT}"
                          ) from err
    if scheduler is not None:
        try:
            client = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, ValueError) as err:  # TimeoutError is an OSError
            raise ConfigError(
                f"{scheduler}: cannot reach the Dask scheduler ({err}); start one with "
                "'dask scheduler' (and workers with 'dask worker ADDRESS'), or leave out the "
                "scheduler to use a local cluster", parameter="scheduler") from err
        with client:
            yield client
        return
    # No memory limit: a worker stopped for using most of the machine would only fail
    # the same task again elsewhere. No dashboard: nothing listens that nobody asked for.
    # Dask's own log lines (a heartbeat missed while the cluster closes) are silenced:
    # what a task did comes back as its Outcome.
    with distributed.LocalCluster(
            n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
            memory_limit=0, dashboard_address=None, silence_logs=logging.CRITICAL,
            # the scheduler's HTTP server (health checks) on a free port, not 8787
            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}) as cluster, \
            distributed.Client(cluster) as client:
        yield client


def run_batch(
    manifest_path: str | os.PathLike,
    *,
    out_dir: str | os.PathLike,
    workers: int | None = None,
    scheduler: str | None = None,
    force: bool = False,
    quiet: bool = True,
) -> BatchReport:
    """``deftransfer batch``: run a manifest's correspondences and transfers on Dask.

    The manifest is read and checked first (nothing runs if it is wrong). Results
    that are up to date (:func:`current_record`) are skipped unless ``force``; a cluster
    is started (or reached) only if something is left to do. A task that fails
    (a bad clip) is a failed row of the report, with its one-line error, and the
    others go on; the transfers of a target whose correspondence failed are not run.
    The workers' DeftransferWarnings are warned again here, named after their task.

    Raises
    ------
    ConfigError, MarkerError
        The manifest is wrong, Dask is missing or the scheduler cannot be reached.
    """
    t0 = time.perf_counter()
    if scheduler is not None and workers is not None:
        raise ConfigError("the number of workers is for a local cluster; a cluster reached "
                          "by its scheduler has its own workers: give one or the other",
                          parameter="workers")
    manifest = read_manifest(manifest_path)
    report = BatchReport(out_dir=Path(out_dir), rows=[], seconds=0.0, workers=0)
    corr_jobs, transfer_jobs = batch_jobs(manifest, out_dir)
    from .commands import finish_interrupted

    # what killed runs left half-committed comes first, once per folder
    report.notes += finish_interrupted(*(f for job in transfer_jobs
                                         for f in (job.folder, job.folder / job.clip)))
    todo_corr, todo, outcomes = _left_to_do(corr_jobs, transfer_jobs, force)
    if todo_corr or todo:
        with dask_client(workers, scheduler) as client:
            report.workers = len(client.scheduler_info()["workers"])
            outcomes |= _run_tasks(client, todo_corr, todo, Progress(quiet))
    order = [(job.target, CORRESPONDENCE_ROW) for job in corr_jobs]
    order += [(job.target, job.clip) for job in transfer_jobs]
    report.rows = [outcomes[key] for key in order]
    for row in report.rows:
        for message in row.warnings:
            warnings.warn(f"{row.target}/{row.clip}: {message}", DeftransferWarning,
                          stacklevel=2)
    report.notes += dict.fromkeys(note for row in report.rows for note in row.notes)
    report.seconds = time.perf_counter() - t0
    return report


def _left_to_do(corr_jobs: list[CorrespondenceJob], transfer_jobs: list[TransferJob],
                force: bool) -> tuple[list[CorrespondenceJob], list[TransferJob],
                                      dict[tuple[str, str], Outcome]]:
    """The jobs whose results are not up to date (all of them with ``force``; every
    transfer of a target whose correspondence is redone), and the up-to-date rows."""
    outcomes: dict[tuple[str, str], Outcome] = {}
    todo_corr, todo = [], []
    for job in corr_jobs:
        if force or current_record(job) is None:
            todo_corr.append(job)
        else:
            outcomes[(job.target, CORRESPONDENCE_ROW)] = Outcome(
                target=job.target, clip=CORRESPONDENCE_ROW, status="up to date")
    redone = {job.target for job in todo_corr}
    for job in transfer_jobs:
        record = None if force or job.target in redone else current_record(job)
        if record is None:
            todo.append(job)
        else:
            frames = record.get("frames", 0)
            outcomes[(job.target, job.clip)] = Outcome(
                target=job.target, clip=job.clip, status="up to date",
                frames=frames if isinstance(frames, int) else 0)
    return todo_corr, todo, outcomes


def _run_tasks(client, corr_jobs: list[CorrespondenceJob], transfer_jobs: list[TransferJob],
               progress: Progress) -> dict[tuple[str, str], Outcome]:
    """Submit the tasks (each transfer after its target's correspondence, if that is
    redone) and gather their outcomes as they finish, one bar step each."""
    import distributed

    run = uuid.uuid4().hex[:8]  # the keys name the task, and this run (two may share a cluster)
    futures = {}
    corr = {}
    for job in corr_jobs:
        corr[job.target] = futures[(job.target, CORRESPONDENCE_ROW)] = client.submit(
            correspondence_task, job, pure=False, key=f"correspondence-{job.target}-{run}")
    for job in transfer_jobs:
        ready = corr.get(job.target) or Outcome(target=job.target, clip=CORRESPONDENCE_ROW,
                                                status="up to date")
        futures[(job.target, job.clip)] = client.submit(
            transfer_task, job, ready, pure=False, key=f"transfer-{job.target}-{job.clip}-{run}")
    keys = {future.key: key for key, future in futures.items()}
    outcomes = {}
    with progress.bar(len(futures), "batch", unit="task") as bar:
        for future in distributed.as_completed(list(futures.values())):
            target, clip = keys[future.key]
            try:
                outcomes[(target, clip)] = future.result()
            except Exception as err:  # a worker died too often, or a bug: one line all the same
                text = " ".join(str(err).split()) or type(err).__name__
                outcomes[(target, clip)] = Outcome(
                    target=target, clip=clip, status="failed",
                    error=f"{type(err).__name__}: {text}",
                    traceback="".join(traceback.format_exception(err)))
            bar.update()
    return outcomes

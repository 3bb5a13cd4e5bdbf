"""The source poses of a transfer: read, checked against the source reference, scaled.

A pose file holds one pose (OBJ) or several (glb, pc2, mdd, npz): the formats in
:mod:`deftransfer.io` read them; this gathers them into one array with unique
names and brings them to the reference's size when they were exported at another.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .errors import ConfigError, DeftransferWarning
from .geometry import unique_pairs
from .io import Mesh, pose_format
from .io.frames import ArrayFrames, FileSequenceFrames, Frames, StackedFrames
from .progress import Progress

#: Poses whose best-fit scale to the reference is outside this range get a warning.
POSE_SCALE_TOLERANCE = (0.8, 1.25)

#: At most this many poses, evenly spaced, are measured by :func:`pose_scale_estimate`.
POSE_SCALE_SAMPLE = 64

#: Poses of one file each (OBJ) stay in memory as their check read them while they take
#: at most this many bytes together (the horse's ten poses, 0.2 MB each, are read once
#: instead of three times: 0.5 s of a 7 s horse -> camel job); past it they are let go
#: as they are read, and read again from their files when they are needed.
HELD_POSE_BYTES = 256 * 2**20


def pose_scale_sample(count: int) -> np.ndarray:
    """The poses :func:`pose_scale_estimate` measures of ``count``: all of them up to
    :data:`POSE_SCALE_SAMPLE`, else that many evenly spaced (first and last included).

    >>> pose_scale_sample(3).tolist(), pose_scale_sample(1000)[[0, 1, -1]].tolist()
    ([0, 1, 2], [0, 16, 999])
    """
    return evenly_spaced(count, POSE_SCALE_SAMPLE)


def evenly_spaced(count: int, k: int) -> np.ndarray:
    """Indices of ``k`` of ``count`` items, evenly spaced with the first and the last
    (all of them when ``count <= k``).

    >>> evenly_spaced(3, 5).tolist(), evenly_spaced(10, 4).tolist()
    ([0, 1, 2], [0, 3, 6, 9])
    """
    if count <= k:
        return np.arange(count)
    return np.unique(np.linspace(0, count - 1, k).round().astype(np.int64))


def pose_scale_estimate(V_reference: np.ndarray, F: np.ndarray,
                        poses: np.ndarray | Frames) -> float:
    """The factor that brings ``poses`` to the reference's size.

    The median, over every edge of every pose, of the reference edge length over
    the pose's: articulation bends a mesh but hardly stretches its edges, so this
    finds an export scale even when every pose differs from the reference (for
    the low-poly cat's run cycle it gives 10.00, where best-fit similarities
    give 7.1 to 10.7 depending on the frame).

    Parameters
    ----------
    V_reference : (n, 3) float array
    F : (m, 3) int array
        The triangles of the reference and of every pose.
    poses : (P, n, 3) float array or Frames

    Notes
    -----
    A long clip is measured on :data:`POSE_SCALE_SAMPLE` evenly spaced poses
    (:func:`pose_scale_sample`), so its poses need not be in memory: for up to that
    many poses this is the median over all of them, and an export scale is the same
    in every frame, so a sample finds it as well (on a gallop of 2000 frames
    interpolated from the horse's poses, ``scripts/bench_clip.py``, the sample gives
    1.0163 and the whole clip 1.0167).
    """
    E = unique_pairs(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), 1))
    ref = np.linalg.norm(V_reference[E[:, 0]] - V_reference[E[:, 1]], axis=1)
    sample = pose_scale_sample(len(poses))
    measured = poses if len(sample) == len(poses) else poses[sample]
    measured = np.asarray(measured, np.float64)
    posed = np.linalg.norm(measured[:, E[:, 0]] - measured[:, E[:, 1]], axis=2)
    ok = (posed > 0) & (ref > 0)[None, :]
    if not ok.any():
        return 1.0
    return float(np.median((ref[None, :] / np.where(ok, posed, 1.0))[ok]))


@dataclasses.dataclass(frozen=True, eq=False)
class SourcePoses:
    """The source poses of a transfer, read and checked against the source reference."""

    V: Frames  # (P, n, 3), read lazily
    names: tuple[str, ...]  # output files and morph targets are named after these
    labels: tuple[str, ...]  # where each came from ("walk_03.obj", "run.pc2 (run-0003)")


def read_poses(
    paths: Sequence[Path], reference: Mesh, progress: Progress
) -> SourcePoses:
    """Read and check every pose file against the source reference.

    A file holds one pose (OBJ) or several (glb, pc2, mdd, npz: see
    :mod:`deftransfer.io.formats`); pose names must be unique.
    """
    names: list[str] = []
    labels: list[str] = []
    blocks: list[Frames] = []
    seen: dict[str, Path] = {}
    holding: list[FileSequenceFrames] = []  # poses held as their check read them
    held = 0  # and their bytes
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
            blocks.append(V if isinstance(V, Frames) else ArrayFrames(V))
            if isinstance(V, FileSequenceFrames):
                holding.append(V)
                held += V.held_bytes
            if held > HELD_POSE_BYTES:  # from here on each is let go as it is read
                for frames in holding:
                    frames.release()
                holding.clear()
            bar.update()
    return SourcePoses(V=StackedFrames(blocks, len(reference.V)), names=tuple(names),
                       labels=tuple(labels))


def scaled_poses(
    poses: np.ndarray | Frames, reference: Mesh, pose_scale: float | str | None, where: str
) -> tuple[np.ndarray | Frames, float]:
    """``poses`` brought to the reference's size, and the factor used.

    ``pose_scale`` is the factor, or ``"auto"`` for :func:`pose_scale_estimate`;
    with None the poses are kept as they are, with a warning (naming ``where``)
    when the estimate says they are of another size. Lazy frames stay lazy (scaled
    as they are read). A factor given is used as it is: nothing is measured.
    """
    if pose_scale is not None and pose_scale != "auto":
        return _times(poses, float(pose_scale)), float(pose_scale)
    estimate = pose_scale_estimate(reference.V, reference.F, poses)
    if pose_scale == "auto":
        return _times(poses, estimate), estimate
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


def _times(poses: np.ndarray | Frames, factor: float) -> np.ndarray | Frames:
    if factor == 1.0:  # (x * 1.0 is x, to the bit)
        return poses
    return poses.scaled(factor) if isinstance(poses, Frames) else poses * factor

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
from .io import Mesh, pose_format
from .progress import Progress

#: Poses whose best-fit scale to the reference is outside this range get a warning.
POSE_SCALE_TOLERANCE = (0.8, 1.25)


def pose_scale_estimate(V_reference: np.ndarray, F: np.ndarray, poses: np.ndarray) -> float:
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
    poses : (P, n, 3) float array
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
    paths: Sequence[Path], reference: Mesh, progress: Progress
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


def scaled_poses(
    poses: np.ndarray, reference: Mesh, pose_scale: float | str | None, where: str
) -> tuple[np.ndarray, float]:
    """``poses`` brought to the reference's size, and the factor used.

    ``pose_scale`` is the factor, or ``"auto"`` for :func:`pose_scale_estimate`;
    with None the poses are kept as they are, with a warning (naming ``where``)
    when the estimate says they are of another size.
    """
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

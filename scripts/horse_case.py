"""The horse onto itself re-meshed, finer in one region: a case with exact truth.

    python scripts/horse_case.py --from ../shared/data/sumner [--levels 2]

Deformation transfer from a mesh onto another meshing of the same shape has a
known answer: the source's poses themselves. The target is the paper's horse

* refined in its head and neck (triangle centroids with z > 0.25, 29 % of the
  triangles): ``--levels`` rounds of sqrt(3) subdivision (a centroid in every
  triangle, then the region's old edges flipped), each making the region's
  triangles three times as many;
* re-meshed on its edge midpoints (:func:`face_case.edge_midpoint_remesh`), so no
  vertex is shared with the source;
* scaled 1.3, turned and moved.

Every target vertex is a fixed mean of horse vertices, so the same means of a
horse pose are its exact truth. Markers are the horse -> camel file's 124 horse
vertices, each paired with the midpoint of its first edge. ``scripts/bench.py
--horse`` and the tests build the case in memory with :func:`build_horse_case`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from face_case import FaceCase, edge_midpoint_remesh  # noqa: E402

from deftransfer.io import read_config, read_obj, read_obj_pose  # noqa: E402
from deftransfer.similarity import Similarity  # noqa: E402

#: The refined region: triangles whose centroid has z above this (the head and neck).
REGION_Z = 0.25
#: Where the re-meshed horse stands.
PLACEMENT = Similarity(
    1.3, Rotation.from_euler("zy", [40, -70], degrees=True).as_matrix(), [2.0, 0.5, -1.0]
)


def sqrt3_refine(
    X: np.ndarray, F: np.ndarray, region: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One round of sqrt(3) subdivision (Kobbelt 2000) of the triangles ``region``.

    ``X`` is (n, 3) or a stack (P, n, 3) of one mesh's poses; each region triangle
    gets its centroid as a new vertex (appended) and is split in three; an old edge
    between two region triangles is then flipped to join their centroids. Returns
    (X', F', the mask of F' in the refined region).
    """
    r = np.flatnonzero(region)
    n = X.shape[-2]
    centroid = n + np.arange(len(r))
    X = np.concatenate([X, X[..., F[r], :].mean(axis=-2)], axis=-2)
    # Half-edges u -> v of the region's triangles, with their triangle's centroid.
    u = F[r].ravel()
    v = F[r][:, [1, 2, 0]].ravel()
    c = np.repeat(centroid, 3)
    key = np.minimum(u, v) * n + np.maximum(u, v)
    order = np.argsort(key, kind="stable")
    same = key[order][1:] == key[order][:-1]
    twin = np.full(len(u), -1)
    twin[order[1:][same]] = order[:-1][same]
    twin[order[:-1][same]] = order[1:][same]
    inner = twin >= 0
    # An inner half-edge u -> v of centroid c, its twin's centroid c', gives (u, c', c);
    # the region's border keeps (u, v, c).
    split = np.stack([u, np.where(inner, c[twin], v), c], axis=1)
    F_new = np.concatenate([F[~region], split])
    in_region = np.r_[np.zeros((~region).sum(), bool), np.ones(len(split), bool)]
    return X, F_new, in_region


def build_horse_case(sumner: Path, levels: int = 2) -> FaceCase:
    """The horse, its 10 poses, the re-meshed horse and its exact truth (see the module)."""
    config = read_config(sumner / "markers-horse-camel.yml")
    horse = read_obj(config.source_reference)
    poses = np.stack([read_obj_pose(p, horse) for p in config.source_poses])
    X = np.concatenate([horse.V[None], poses])  # the reference and poses, one linear map
    F = horse.F
    region = X[0][F].mean(axis=1)[:, 2] > REGION_Z
    for _ in range(levels):
        X, F, region = sqrt3_refine(X, F, region)
    n = X.shape[1]
    edges, F_target = edge_midpoint_remesh(F, n)
    X = PLACEMENT.apply(X[:, edges].mean(axis=2))
    # Each marker's first edge (lowest index): one look-up per marker.
    first = np.full(n, -1)
    flat = edges.ravel()[::-1]
    first[flat] = np.repeat(np.arange(len(edges)), 2)[::-1]
    markers = np.stack([config.markers[:, 0], first[config.markers[:, 0]]], axis=1)
    names = tuple(Path(p).stem for p in config.source_poses)
    return FaceCase(V_source=horse.V, F_source=horse.F, source_poses=poses, V_target=X[0],
                    F_target=F_target, truth=X[1:], markers=markers, names=names)


def truth_errors(results: np.ndarray, case: FaceCase) -> dict:
    """Distance to the truth, % of the target's bbox diagonal (each pose's mean difference
    taken out, as the README's comparison with the paper's poses): mean over poses of the
    RMS, of the max, and the max."""
    diag = float(np.linalg.norm(np.ptp(case.V_target, axis=0)))
    d = results - case.truth
    d -= d.mean(axis=1, keepdims=True)
    e = 100 * np.linalg.norm(d, axis=-1) / diag
    return {"rms_percent": float(np.sqrt((e**2).mean(axis=1)).mean()),
            "mean_max_percent": float(e.max(axis=1).mean()), "max_percent": float(e.max())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--from", dest="src", type=Path, required=True,
                        help="the sumner folder (e.g. ../shared/data/sumner)")
    parser.add_argument("--levels", type=int, default=2,
                        help="sqrt(3) rounds in the head and neck (default 2)")
    args = parser.parse_args()
    case = build_horse_case(args.src, args.levels)
    print(f"horse: {len(case.V_source)} v / {len(case.F_source)} t -> re-meshed "
          f"{len(case.V_target)} v / {len(case.F_target)} t, {len(case.markers)} markers, "
          f"{len(case.names)} poses")


if __name__ == "__main__":
    main()

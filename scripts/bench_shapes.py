"""Blendshapes on a whole head: the time a shape costs after the correspondence, and
what the transfer keeps rigid, still and closed.

    python scripts/bench_shapes.py [--data ../shared/data/ict-head] [--shapes 52]

The ICT FaceKit head (26,719 vertices, 56 pieces) onto its identity008, the same
topology, so the correspondence is every triangle with itself and the truth is the
model's: identity + (expression - generic). The 68 landmarks are the markers. The
12 expressions, a look shape that turns the left eyeball 15 degrees about its
centre, and mixes of two expressions at random weights, up to ``--shapes``: each
has its own still set, so each needs a factorisation of its free block.

It times every shape through ``Transfer.transfer_many`` in batches of POSE_BATCH
(CPU and wall seconds, and each stage's CPU time, ``Transfer.timings``; the machine is
shared, so CPU time is the steadier figure),
with the still sets factorised in the base factorisation's order (now) and each in
an order of its own (before), and checks that they agree. Then the figures:
lower teeth in jawOpen and the turned eyeball (RMS deviation from their best rigid
motion over their RMS radius; the eyeball's angle against 15 degrees), the vertices
each shape leaves still on the target (p95 distance from rest over the diagonal),
and the lid margins in the blinks (the share of their true motion they make).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from deftransfer.geometry import bbox_diagonal, vertex_components  # noqa: E402
from deftransfer.io import read_obj, read_obj_pose  # noqa: E402
from deftransfer.rigid import rigid_fits  # noqa: E402
from deftransfer.settings import POSE_BATCH, Constraints  # noqa: E402
from deftransfer.transfer import Transfer  # noqa: E402

EXPRESSIONS = ("browInnerUp_L", "eyeBlink_L", "eyeBlink_R", "eyeLookDown_R", "eyeSquint_L",
               "jawForward", "jawLeft", "jawOpen", "mouthClose", "mouthPucker",
               "mouthRollUpper", "mouthSmile_R")
LOOK_DEGREES = 15.0


def head_case(folder: Path, count: int, seed: int = 7):
    src = read_obj(folder / "generic_neutral_mesh.obj")
    V, F = src.V, src.F
    V_t = read_obj_pose(folder / "identity008.obj", src)
    poses = [read_obj_pose(folder / f"{name}.obj", src) for name in EXPRESSIONS]
    names = list(EXPRESSIONS)
    _, piece = vertex_components(len(V), F)
    eyeball = piece == piece[21451]  # the left sclera (README: 21451-24590 eyeballs)
    look = V.copy()
    c = V[eyeball].mean(axis=0)
    a = np.radians(LOOK_DEGREES)
    turn = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    look[eyeball] = (V[eyeball] - c) @ turn.T + c
    poses.append(look)
    names.append("eyeLookLeft_L")
    rng = np.random.default_rng(seed)
    base = np.stack(poses) - V
    while len(poses) < count:
        i, j = rng.choice(len(EXPRESSIONS), 2, replace=False)
        u, w = rng.uniform(0.3, 1.0, 2)
        poses.append(V + u * base[i] + w * base[j])
        names.append(f"{EXPRESSIONS[i]}*{u:.2f}+{EXPRESSIONS[j]}*{w:.2f}")
    landmarks = json.loads((folder / "vertex_indices.json").read_text())["idx_to_landmark_verts"]
    markers = np.c_[landmarks, landmarks]
    return V, F, V_t, np.stack(poses[:count]), names[:count], markers, piece, eyeball, src


def timed(solver: Transfer, poses: np.ndarray) -> tuple[np.ndarray, float, float]:
    cpu, wall = time.process_time(), time.perf_counter()
    out = np.concatenate([solver.transfer_many(poses[i:i + POSE_BATCH])
                          for i in range(0, len(poses), POSE_BATCH)])
    return out, time.process_time() - cpu, time.perf_counter() - wall


def deviation(V_rest: np.ndarray, V_pose: np.ndarray) -> tuple[float, np.ndarray]:
    fit = rigid_fits(sp.csr_matrix(np.ones((1, len(V_rest)))), V_rest, V_pose[None],
                     precise=True)
    return float(fit.residual[0, 0] / fit.radius[0]), fit.rotation[0, 0]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=Path(os.environ.get(
        "DEFTRANSFER_DATA", ROOT.parent / "shared" / "data")) / "ict-head")
    parser.add_argument("--shapes", type=int, default=52)
    parser.add_argument("--solver", default="auto")
    args = parser.parse_args(argv)
    V, F, V_t, poses, names, markers, piece, eyeball, src = head_case(args.data, args.shapes)
    pairs = np.c_[np.arange(len(F)), np.arange(len(F))]
    kw = dict(V_source=V, F_source=F, V_target=V_t, F_target=F, pairs=pairs, markers=markers,
              constraints=Constraints().for_shapes(), solver=args.solver,
              source_parts=src.parts, target_parts=src.parts)
    t = time.perf_counter()
    solver = Transfer(**kw)
    print(f"head: {len(V)} vertices, {len(F)} triangles; factorised in "
          f"{time.perf_counter() - t:.2f} s ({solver.backend}); {len(poses)} shapes")
    rows = {}
    for label, share in (("before: each still set in its own order", False),
                         ("now: in the base factorisation's order", True)):
        solver = Transfer(**kw)
        solver.share_order = share
        solver.clock = time.process_time  # the stages in CPU time, as the totals
        X, cpu, wall = timed(solver, poses)
        rows[share] = X
        print(f"{label}: {1000 * cpu / len(poses):.1f} ms CPU a shape "
              f"({1000 * wall / len(poses):.1f} ms wall), {cpu:.2f} s CPU for all; "
              f"{solver.factorisations} factorisations; stages (CPU ms a shape): "
              + ", ".join(f"{k} {1000 * v / len(poses):.1f}" for k, v in solver.timings.items()))
    print(f"largest difference between the two: {np.abs(rows[True] - rows[False]).max():.1e}")
    X = rows[True]
    truth = V_t + poses - V
    diag = bbox_diagonal(V_t)
    jaw = names.index("jawOpen")
    lower = [g for g in np.unique(piece[17039:21451]) if
             np.linalg.norm(poses[jaw][piece == g] - V[piece == g], axis=1).max() > 1e-3 * diag]
    teeth = max(deviation(V_t[piece == g], X[jaw][piece == g])[0] for g in lower)
    source_teeth = max(deviation(V[piece == g], poses[jaw][piece == g])[0] for g in lower)
    print(f"jawOpen lower teeth ({len(lower)}): rigid to {teeth:.1e} of their radius "
          f"(the source's own {source_teeth:.1e})")
    look = names.index("eyeLookLeft_L")
    dev, R = deviation(V_t[eyeball], X[look][eyeball])
    angle = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    print(f"turned eyeball: rigid to {dev:.1e}, turned {angle:.3f} degrees "
          f"(the source {LOOK_DEGREES})")
    still_p95 = []
    for p in range(len(poses)):
        still = solver.still_vertices(poses[p])
        if still.any():
            still_p95.append(np.percentile(np.linalg.norm(X[p][still] - V_t[still], axis=1), 95))
    print(f"still vertices: p95 distance from rest at most {max(still_p95) / diag:.1e} of the "
          f"diagonal over the shapes")
    for blink in ("eyeBlink_L", "eyeBlink_R"):
        p = names.index(blink)
        motion = truth[p] - V_t
        size = np.linalg.norm(motion, axis=1)
        margin = np.flatnonzero(size >= np.percentile(size[size > 0], 99))  # the lids' edge
        made = np.einsum("ij,ij->i", X[p][margin] - V_t[margin], motion[margin]) / size[margin]**2
        print(f"{blink}: lid margins ({len(margin)} vertices) make {100 * made.mean():.1f} % "
              f"of their true motion (min {100 * made.min():.1f} %)")
    err = np.linalg.norm(X - truth, axis=2).max(axis=1) / diag
    print("largest error from the truth, per shape, over the diagonal: "
          + ", ".join(f"{n} {e:.1e}" for n, e in zip(names[:13], err[:13], strict=True)))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The whole-head benchmark: the ICT head's 13 shapes onto another identity, 68 landmarks only.

    python scripts/bench_head.py --from ../shared/data/ict-head [--same-topology] [--no-transfer]

Builds the case (:mod:`head_case`), times the correspondence (and the process's peak
memory after it), and says per part what fraction of the target's triangles are
paired with the right part (the part they were made from) and with a wrong one.
Then it transfers the 13 shapes with the ``Transfer`` solver as it is, as ``transfer
--shapes`` would (``still`` on, and contacts and the parts' names where this version has
them), and measures against the truth:

* skin / teeth motion error: RMS |result - truth| over RMS |truth - rest| on the
  part's vertices (M_Face + M_BackHead; M_Teeth), per shape that moves the part (by at
  least 5 % of the most any shape does) and their mean;
* eyelid margins in the blinks: the skin vertices whose true motion is at least 80 %
  of the blink's largest (the upper lid's margin), their motion projected on the true
  motion, in % of it (100 % closes the eye as the truth does);
* lower-teeth rigidity in jawOpen: each moving tooth's RMS deviation from its best
  rigid motion (Kabsch), over the tooth's bounding-box diagonal; the worst tooth (and
  the truth's own, the model's blendshape being a linear turn);
* the turned eyeball (eyeTurn_L): its deviation from a rigid motion over its size, and
  its best rotation's angle minus the truth's 15 degrees;
* parts left still: over the target vertices a shape does not move, the 95th
  percentile of their drift, in % of the target's bounding-box diagonal (worst shape).
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from head_case import HeadCase, build_head_case  # noqa: E402

from deftransfer.correspondence import correspond  # noqa: E402


def cpu_seconds() -> float:
    """User + system CPU time of the process so far (what wall time is, on a quiet machine
    and one core; the shared machine's load inflates wall time, much less this)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def peak_mib() -> float:
    """The process's peak resident memory so far (MiB; ru_maxrss is KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def part_vertices(case: HeadCase, *names: str) -> np.ndarray:
    tri = np.concatenate([case.parts_target.triangles(n) for n in names])
    return np.unique(case.F_target[tri])


def pairing_by_part(case: HeadCase, corr) -> list[tuple[str, float, float]]:
    """Per material: the fraction of its target triangles paired only with the right part,
    and the fraction paired with any wrong one."""
    labels = corr.pieces.source_labels
    source_piece = labels[case.F_source[:, 0]]
    right = source_piece[case.piece_truth]
    ok = source_piece[corr.pairs[:, 0]] == right[corr.pairs[:, 1]]
    material = case.parts_target.of_triangle
    out = []
    for k, name in enumerate(case.parts_target.names):
        tri = np.flatnonzero(material == k)
        sel = material[corr.pairs[:, 1]] == k
        bad = np.unique(corr.pairs[sel & ~ok, 1])
        good = np.setdiff1d(np.unique(corr.pairs[sel & ok, 1]), bad)
        out.append((name, len(good) / len(tri), len(bad) / len(tri)))
    return out


def rigid_deviation(X: np.ndarray, Y: np.ndarray) -> tuple[float, float]:
    """RMS deviation of ``Y`` from the best rigid motion of ``X`` (over X's bbox diagonal),
    and that motion's angle in degrees."""
    cx, cy = X.mean(axis=0), Y.mean(axis=0)
    U, _, Vt = np.linalg.svd((Y - cy).T @ (X - cx))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    fit = (X - cx) @ R.T + cy
    rms = float(np.sqrt(((Y - fit) ** 2).sum(axis=1).mean()))
    angle = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
    return rms / float(np.linalg.norm(np.ptp(X, axis=0))), angle


def transfer_figures(case: HeadCase, results: np.ndarray) -> dict:
    names = list(case.names)
    rest = case.V_target
    motion = case.truth - rest
    diag = float(np.linalg.norm(np.ptp(rest, axis=0)))

    def motion_error(vertices):
        """Per shape that moves the part (RMS motion at least 5 % of the shape that moves
        it most: a shape that barely touches it says little), and their mean."""
        m = np.sqrt((motion[:, vertices] ** 2).sum(-1).mean(-1))
        e = np.sqrt(((results[:, vertices] - case.truth[:, vertices]) ** 2).sum(-1).mean(-1))
        moving = np.flatnonzero(m >= 0.05 * m.max())
        per = {names[p]: round(float(e[p] / m[p]), 4) for p in moving.tolist()}
        return float(np.mean(list(per.values()))), per

    skin = part_vertices(case, "M_Face", "M_BackHead")
    teeth = part_vertices(case, "M_Teeth")
    figures = {}
    for key, vertices in (("skin", skin), ("teeth", teeth)):
        figures[f"{key}_motion_error"], figures[f"{key}_motion_error_per_shape"] = (
            motion_error(vertices))
    lids = []
    for name in ("eyeBlink_L", "eyeBlink_R"):
        p = names.index(name)
        true = motion[p, skin]
        length = np.linalg.norm(true, axis=1)
        margin = length >= 0.8 * length.max()
        got = (results[p, skin] - rest[skin])[margin]
        lids.append(100 * float(((got * true[margin]).sum(1) / length[margin] ** 2).mean()))
    figures["eyelid_closure_percent"] = lids
    # Lower teeth in jawOpen: the teeth pieces the truth moves.
    p = names.index("jawOpen")
    labels = corr_target_labels(case)
    worst = worst_truth = 0.0
    for piece in np.unique(labels[teeth]).tolist():
        at = np.flatnonzero(labels == piece)
        if np.linalg.norm(motion[p, at], axis=1).max() < 1e-6 * diag:
            continue
        worst = max(worst, rigid_deviation(rest[at], results[p, at])[0])
        worst_truth = max(worst_truth, rigid_deviation(rest[at], case.truth[p, at])[0])
    figures["lower_teeth_rigidity"] = worst
    figures["lower_teeth_rigidity_truth"] = worst_truth
    p = names.index("eyeTurn_L")
    eye = part_vertices(case, "M_ScleraLeft", "M_IrisLeft")
    dev, angle = rigid_deviation(rest[eye], results[p, eye])
    figures["eyeball_rigidity"] = dev
    figures["eyeball_angle_error_degrees"] = angle - 15.0
    still = []
    for p in range(len(names)):
        at = np.linalg.norm(motion[p], axis=1) <= 1e-9 * diag
        if at.any():
            drift = np.linalg.norm(results[p, at] - rest[at], axis=1)
            still.append(100 * float(np.percentile(drift, 95)) / diag)
    figures["still_p95_percent_of_diagonal"] = max(still)
    return figures


def corr_target_labels(case: HeadCase) -> np.ndarray:
    from deftransfer.geometry import vertex_components

    return vertex_components(len(case.V_target), case.F_target)[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--from", dest="src", type=Path, required=True,
                        help="the ict-head folder (e.g. ../shared/data/ict-head)")
    parser.add_argument("--same-topology", action="store_true",
                        help="the identity placed, not re-meshed")
    parser.add_argument("--no-transfer", action="store_true",
                        help="the correspondence's figures only")
    args = parser.parse_args()
    case = build_head_case(args.src, same_topology=args.same_topology)
    before = peak_mib()
    t0, c0 = time.perf_counter(), cpu_seconds()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        corr = correspond(V_source=case.V_source, F_source=case.F_source,
                          V_target=case.V_target, F_target=case.F_target, markers=case.markers,
                          parts_source=case.parts_source, parts_target=case.parts_target)
    seconds, cpu = time.perf_counter() - t0, cpu_seconds() - c0
    kind = "same topology" if args.same_topology else "re-meshed"
    print(f"head ({kind}): {len(case.V_source)} -> {len(case.V_target)} vertices, "
          f"{len(case.markers)} markers")
    print(f"correspondence: {seconds:.1f} s ({cpu:.1f} s CPU), process peak {peak_mib():.0f} "
          f"MiB (after the case: {before:.0f} MiB); {corr.pieces.summary()}")
    for w in caught:
        print(f"  warning: {w.message}")
    for name, good, bad in pairing_by_part(case, corr):
        print(f"  {name:16s} target triangles paired with the right part only {100 * good:6.2f} %"
              f", with a wrong part {100 * bad:5.2f} %")
    if args.no_transfer:
        return
    import inspect

    from deftransfer.settings import Constraints
    from deftransfer.transfer import Transfer

    # As `transfer --shapes` transfers blendshapes: `still` on (and contacts, rigid parts
    # by name, where this version's Transfer has them).
    shapes = Constraints(still=True)
    shapes = shapes.for_shapes() if hasattr(shapes, "for_shapes") else shapes
    extra = ({"source_parts": case.parts_source, "target_parts": case.parts_target}
             if "source_parts" in inspect.signature(Transfer).parameters else {})
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        solver = Transfer(V_source=case.V_source, F_source=case.F_source,
                          V_target=case.V_target, F_target=case.F_target, pairs=corr.pairs,
                          markers=corr.markers, similarity=corr.similarity,
                          constraints=shapes, **extra)
        results = solver.transfer_many(case.source_poses)
    print(f"transfer ({len(case.names)} shapes, as transfer --shapes): "
          f"{time.perf_counter() - t0:.1f} s, process peak {peak_mib():.0f} MiB")
    for key, value in transfer_figures(case, results).items():
        print(f"  {key}: {value if isinstance(value, dict) else np.round(value, 4).tolist()}")


if __name__ == "__main__":
    main()

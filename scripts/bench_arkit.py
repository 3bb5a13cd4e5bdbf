"""Figures of ``deftransfer arkit``: the template's shapes on ICT identities and on a warped head.

    python scripts/bench_arkit.py --from ../shared/data/ict-head [--same-topology] [--out DIR]

1. An ICT identity as the target (scripts/head_case.py: another identity, every part
   re-meshed, scaled, turned Z-up; 68 landmark markers), through ``run_arkit`` with the
   template's own names: per given shape the face-and-scalp motion error (RMS error over
   the truth's RMS motion), the lids' closure in the blinks (share of the truth's lid
   motion along it), the lower teeth's rigidity in jawOpen (RMS deviation from the best
   rigid motion, % of the tooth's diagonal; the truth's own beside it), and how far still
   vertices drift (p95, % of the head's diagonal).
2. A head that is none of ICT's: the same target warped by a smooth non-similarity (wider
   at the crown, flatter face, by up to 25 %). Its truth is unknown, so: every shape is
   finite; a vertex whose template counterpart does not move stays exactly still; the
   rest where nothing moves is the target exactly; each shape's largest motion against the
   template's, scaled to the target.
3. Wall and process CPU time of the whole command (correspondence and every shape) on each,
   and on the identity again with its correspondence reused (``--correspondence``).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from bench_head import part_vertices, rigid_deviation  # noqa: E402
from head_case import build_head_case, write_head_case  # noqa: E402

from deftransfer.commands import run_arkit  # noqa: E402
from deftransfer.errors import caught_warnings  # noqa: E402
from deftransfer.geometry import vertex_components  # noqa: E402
from deftransfer.io import read_mesh  # noqa: E402
from deftransfer.io.npz import npz_poses  # noqa: E402
from deftransfer.io.template import read_template  # noqa: E402
from deftransfer.settings import OutputOptions, TemplateOptions  # noqa: E402


def arkit_results(case, folder: Path, correspondence: Path | None = None
                  ) -> tuple[dict, float, float, list[str]]:
    """``run_arkit --names ict`` on the case's target: shape -> (n_t, 3), wall s, CPU s;
    ``correspondence``: an earlier run's, reused (``--correspondence``), into ``out2``."""
    if correspondence is None:
        write_head_case(case, folder)
    out = folder / ("out" if correspondence is None else "out2")
    t0, c0 = time.perf_counter(), time.process_time()
    with caught_warnings() as seen:
        run_arkit(folder / "target.obj", folder / "markers.yml", out_dir=out,
                  correspondence=correspondence, template=TemplateOptions(names="ict"),
                  output=OutputOptions(formats=("npz",), html=False))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    names, frames = npz_poses(out / "target.npz", read_mesh(folder / "target.obj"))
    return dict(zip(names, np.asarray(frames), strict=True)), wall, cpu, list(seen)


def identity_figures(case, results: dict) -> dict:
    rest, diag = case.V_target, float(np.linalg.norm(np.ptp(case.V_target, axis=0)))
    skin = part_vertices(case, "M_Face", "M_BackHead")
    figures: dict = {"skin_motion_error": {}, "still_p95_percent_of_diagonal": 0.0}
    for p, name in enumerate(case.names):
        if name not in results:
            continue
        truth, got = case.truth[p], results[name]
        motion = np.linalg.norm(truth - rest, axis=1)
        figures["skin_motion_error"][name] = round(float(
            np.sqrt(((got[skin] - truth[skin]) ** 2).sum(1).mean())
            / np.sqrt((motion[skin] ** 2).mean())), 4)
        still = motion <= 1e-9 * diag
        drift = np.linalg.norm(got[still] - rest[still], axis=1)
        figures["still_p95_percent_of_diagonal"] = max(
            figures["still_p95_percent_of_diagonal"], 100 * float(np.percentile(drift, 95)) / diag)
    lids = []
    for name in ("eyeBlink_L", "eyeBlink_R"):
        p = case.names.index(name)
        true = case.truth[p, skin] - rest[skin]
        length = np.linalg.norm(true, axis=1)
        margin = length >= 0.8 * length.max()
        got = (results[name][skin] - rest[skin])[margin]
        lids.append(round(100 * float(((got * true[margin]).sum(1)
                                       / length[margin] ** 2).mean()), 1))
    figures["eyelid_closure_percent"] = lids
    p = case.names.index("jawOpen")
    teeth, labels = part_vertices(case, "M_Teeth"), vertex_components(len(rest), case.F_target)[1]
    worst = worst_truth = 0.0
    for piece in np.unique(labels[teeth]).tolist():
        at = np.flatnonzero(labels == piece)
        if np.linalg.norm(case.truth[p, at] - rest[at], axis=1).max() < 1e-6 * diag:
            continue
        worst = max(worst, rigid_deviation(rest[at], results["jawOpen"][at])[0])
        worst_truth = max(worst_truth, rigid_deviation(rest[at], case.truth[p, at])[0])
    figures["lower_teeth_rigidity_percent"] = round(100 * worst, 3)
    figures["lower_teeth_rigidity_truth_percent"] = round(100 * worst_truth, 3)
    return figures


def warped(case):
    """The case's target warped smoothly: not a similarity, not an ICT identity."""
    V = case.V_target
    c, lo, hi = V.mean(0), V.min(0), V.max(0)
    height = (V[:, 2] - lo[2]) / (hi[2] - lo[2])  # Z-up after head_case's placement
    W = V.copy()
    W[:, 0] = c[0] + (V[:, 0] - c[0]) * (0.9 + 0.25 * height)
    W[:, 1] = c[1] + (V[:, 1] - c[1]) * 0.85
    return dataclasses.replace(case, V_target=W)


def stranger_figures(case, results: dict, template) -> dict:
    rest, diag = case.V_target, float(np.linalg.norm(np.ptp(case.V_target, axis=0)))
    scale = diag / float(np.linalg.norm(np.ptp(template.mesh.V, axis=0)))
    finite, still_max, ratios, exact, p99 = True, 0.0, {}, [], 0.0
    for name, got in results.items():
        finite &= bool(np.isfinite(got).all())
        template_motion = np.linalg.norm(template.offsets[name], axis=1)
        should_move = case.W @ template_motion > 0
        motion = np.linalg.norm(got - rest, axis=1)
        if (~should_move).any():
            still = motion[~should_move] / diag
            still_max = max(still_max, float(still.max()))
            p99 = max(p99, float(np.percentile(still, 99)))
            exact.append(float((still == 0).mean()))
        ratios[name] = round(float(motion.max() / (scale * template_motion.max())), 2)
    return {"all_finite": finite, "still_max_percent_of_diagonal": 100 * still_max,
            "still_p99_percent_of_diagonal": 100 * p99,
            "still_exactly_still_share_worst_shape": min(exact),
            "largest_motion_over_template": ratios}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--from", dest="ict", type=Path, required=True)
    ap.add_argument("--same-topology", action="store_true")
    ap.add_argument("--out", type=Path, help="keep the runs' folders here")
    ap.add_argument("--warped-only", action="store_true", help="only the warped head")
    args = ap.parse_args()
    template = read_template()
    case = build_head_case(args.ict, same_topology=args.same_topology)
    with tempfile.TemporaryDirectory() as tmp:
        base = args.out or Path(tmp)
        results, wall, cpu, seen = ({}, 0, 0, []) if args.warped_only else arkit_results(
            case, base / "identity")
        print(f"ICT identity ({len(case.V_target)} vertices, {len(results)} shapes): "
              f"{wall:.1f} s wall, {cpu:.1f} s CPU")
        for key, value in (identity_figures(case, results) if results else {}).items():
            print(f"  {key}: {value}")
        if results:
            again, wall, cpu, _ = arkit_results(case, base / "identity",
                                                base / "identity" / "out" / "correspondence.npz")
            same = all(np.array_equal(again[n], results[n]) for n in results)
            print(f"  again with --correspondence (the shapes only): {wall:.1f} s wall, "
                  f"{cpu:.1f} s CPU; the same shapes to the bit: {same}")
        other = warped(case)
        results, wall, cpu, seen = arkit_results(other, base / "warped")
        print(f"warped head ({len(other.V_target)} vertices): {wall:.1f} s wall, {cpu:.1f} s CPU")
        for key, value in stranger_figures(other, results, template).items():
            print(f"  {key}: {value}")
        print(f"  warnings: {[w for w in seen if 'head' in w] or 'none about the head'}")


if __name__ == "__main__":
    main()

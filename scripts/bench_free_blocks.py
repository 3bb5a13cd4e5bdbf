"""Blendshapes' free blocks: the CPU a shape costs, stage by stage, against another checkout.

    python scripts/bench_free_blocks.py [--data ../shared/data/ict-head] [--shapes 52]
                                        [--rounds 5] [--against ../main]

The ICT head case of bench_shapes.py (26,719 vertices, 56 pieces; each shape its own
still set, so its own free block to factorise). Each round runs, in a child process per
checkout (this one, then ``--against``'s, so the two see the same load), every shape
through ``Transfer.transfer_many`` in batches of POSE_BATCH twice (the first warms the
caches), the stages timed in CPU seconds (``Transfer.clock = time.process_time``). It
prints each checkout's medians over the rounds, CPU ms a shape in all and per stage
(``solve``: the still sets' factorisations, the back-substitutions and the contacts'
closing), the load, and the largest difference between the two checkouts' results.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def measure(checkout: Path, data: Path, shapes: int, out: Path) -> None:
    """One child's run of ``checkout``'s deftransfer: the figures to ``out``.json and the
    results to ``out``.npy."""
    # Python put this script's folder first, and bench_shapes puts its own checkout first.
    here = Path(__file__).resolve().parent
    sys.path[:] = [str(checkout / "scripts"), str(checkout)] + [
        p for p in sys.path if Path(p or ".").resolve() != here]
    from bench_shapes import head_case

    import deftransfer
    from deftransfer.settings import POSE_BATCH, Constraints
    from deftransfer.transfer import Transfer

    if Path(deftransfer.__file__).resolve().parent.parent != checkout:
        raise SystemExit(f"measured {deftransfer.__file__}, not {checkout}'s deftransfer")

    V, F, V_t, poses, _, markers, _, _, src = head_case(data, shapes)
    pairs = np.c_[np.arange(len(F)), np.arange(len(F))]
    kw = dict(V_source=V, F_source=F, V_target=V_t, F_target=F, pairs=pairs, markers=markers,
              constraints=Constraints().for_shapes(), source_parts=src.parts,
              target_parts=src.parts)
    for _ in range(2):  # the first run warms the caches
        solver = Transfer(**kw)
        solver.clock = time.process_time
        cpu = time.process_time()
        X = np.concatenate([solver.transfer_many(poses[i:i + POSE_BATCH])
                            for i in range(0, len(poses), POSE_BATCH)])
        cpu = time.process_time() - cpu
    figures = {"all": 1000 * cpu / shapes}
    figures.update({k: 1000 * v / shapes for k, v in solver.timings.items()})
    figures["factorisations"] = solver.factorisations
    out.with_suffix(".json").write_text(json.dumps(figures))
    np.save(out.with_suffix(".npy"), X)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=Path(os.environ.get(
        "DEFTRANSFER_DATA", ROOT.parent / "shared" / "data")) / "ict-head")
    parser.add_argument("--shapes", type=int, default=52)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--against", type=Path, help="another deftransfer checkout")
    parser.add_argument("--child", type=Path, nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        measure(args.child[0].resolve(), args.data, args.shapes, args.child[1])
        return 0
    checkouts = [ROOT] + ([args.against.resolve()] if args.against else [])
    runs: dict[Path, list[dict]] = {c: [] for c in checkouts}
    results: dict[Path, np.ndarray] = {}
    loads = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for i, checkout in enumerate(checkouts):
                loads.append(os.getloadavg()[0])
                out = Path(tmp) / f"run{r}_{i}"
                subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child",
                                str(checkout), str(out), "--data", str(args.data.resolve()),
                                "--shapes", str(args.shapes)], check=True, cwd=checkout)
                runs[checkout].append(json.loads(out.with_suffix(".json").read_text()))
                results[checkout] = np.load(out.with_suffix(".npy"))
    print(f"{args.shapes} shapes, {args.rounds} rounds, load average "
          f"{min(loads):.1f}-{max(loads):.1f}; CPU ms a shape, medians:")
    for checkout in checkouts:
        keys = runs[checkout][0].keys()
        medians = {k: np.median([run[k] for run in runs[checkout]]) for k in keys}
        print(f"  {checkout}: " + ", ".join(
            f"{k} {v:.0f}" if k == "factorisations" else f"{k} {v:.1f}"
            for k, v in medians.items()))
    if len(checkouts) == 2:
        a, b = (results[c] for c in checkouts)
        print(f"largest difference between the two: {np.abs(a - b).max():.1e} "
              f"({'bit for bit the same' if np.array_equal(a, b) else 'not bit for bit'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

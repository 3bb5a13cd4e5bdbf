"""Make the common marker mistakes on real pairs and show what deftransfer says about each.

For every pair (the demo, and the reference data when ../shared/data is there) and
every mistake: the warnings of the marker checks (``deftransfer.diagnostics``), the
fraction of target triangles left without a partner, and how far the deformed
source stays from the target (mean and 95th percentile, % of the target's size).
The thresholds in ``deftransfer/settings.py`` were set from this table.

    python scripts/marker_mistakes.py [--data ../shared/data] [--only cat-dog]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from deftransfer import diagnostics  # noqa: E402
from deftransfer.correspondence import correspond  # noqa: E402
from deftransfer.errors import DeftransferError  # noqa: E402
from deftransfer.io import read_markers, read_obj  # noqa: E402


def pairs(data: Path) -> dict[str, tuple[Path, Path, Path]]:
    demo = ROOT / "deftransfer" / "demo"
    out = {"demo": (demo / "source.obj", demo / "target.obj", demo / "markers.yml")}
    low, su = data / "lowpoly", data / "sumner"
    out["cat-dog"] = (low / "cat/cat_reference.obj", low / "dog/dog_reference.obj",
                      low / "markers-cat-dog.yml")
    out["cat-lion"] = (su / "cat-poses/cat-reference.obj", su / "lion-poses/lion-reference.obj",
                       su / "markers-cat-lion.yml")
    out["horse-camel"] = (su / "horse-poses/horse-reference.obj",
                          su / "camel-poses/camel-reference.obj", su / "markers-horse-camel.yml")
    return {k: v for k, v in out.items() if all(p.is_file() for p in v)}


def mistakes(M: np.ndarray, n_s: int, n_t: int) -> dict[str, np.ndarray]:
    """The good markers and each mistake made on them (pairs that would fall out of range
    are left out, as they would be refused with an error instead)."""
    k = len(M)
    one = M + 1
    swapped = M[:, ::-1]
    dup = M.copy()
    dup[5, 1] = M[6, 1]
    outlier = M.copy()
    # A click on a wrong spot: a target vertex chosen at random (fixed seed), not a marker's.
    rng = np.random.default_rng(3)
    outlier[3, 1] = rng.choice(np.setdiff1d(np.arange(n_t), M[:, 1]))
    return {
        "good": M,
        "one-based": one[(one[:, 0] < n_s) & (one[:, 1] < n_t)],
        "swapped": swapped[(swapped[:, 0] < n_s) & (swapped[:, 1] < n_t)],
        "duplicate-target": dup,
        "outlier": outlier,
        "few-markers": M[np.linspace(0, k - 1, 6).astype(int)],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    parser.add_argument("--only", help="one pair: demo, cat-dog, cat-lion or horse-camel")
    args = parser.parse_args()
    print("| pair | markers | warnings | unmatched | mean / p95 distance "
          "| checks: before / after |")
    print("|---|---|---|---|---|---|")
    for name, (s, t, m) in pairs(Path(args.data)).items():
        if args.only and name != args.only:
            continue
        src, tgt = read_obj(s), read_obj(t)
        for mistake, M in mistakes(read_markers(m), len(src.V), len(tgt.V)).items():
            t0 = time.perf_counter()
            found = diagnostics.marker_findings(V_source=src.V, F_source=src.F, V_target=tgt.V,
                                                F_target=tgt.F, markers=M)
            t_before = time.perf_counter() - t0
            try:
                corr = correspond(V_source=src.V, F_source=src.F, V_target=tgt.V,
                                  F_target=tgt.F, markers=M)
            except DeftransferError as err:
                kinds = ", ".join(f.kind for f in found) or "none"
                print(f"| {name} | {mistake} ({len(M)}) | {kinds} | error: {err} | | |")
                continue
            t0 = time.perf_counter()
            fit = diagnostics.fit_findings(V_source_deformed=corr.V_source_deformed,
                                           F_source=src.F, V_target=tgt.V, F_target=tgt.F,
                                           pairs=corr.pairs)
            after = fit.findings
            if after:  # as the pipeline does: name the cause, if it is too few markers
                after = after + diagnostics.coverage_findings(V_source=src.V, F_source=src.F,
                                                              markers=M)
            t_after = time.perf_counter() - t0
            kinds = ", ".join(f.kind for f in found + after) or "none"
            print(f"| {name} | {mistake} ({len(M)}) | {kinds} | "
                  f"{100 * fit.unmatched / len(tgt.F):.1f} % | "
                  f"{100 * fit.source_mean:.2f} / {100 * fit.source_p95:.2f} % | "
                  f"{1e3 * t_before:.0f} / {1e3 * t_after:.0f} ms |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Make the common marker mistakes on real pairs and show what deftransfer says about each.

For every pair (the demo, and the reference data when ../shared/data is there) and
every mistake: the warnings of the marker checks (``deftransfer.diagnostics``), the
fraction of target triangles left without a partner, and how far the deformed
source stays from the target (mean and 95th percentile, % of the target's size).
The thresholds in ``deftransfer/settings.py`` were set from this table.

``--subsets N``: small files instead, on every marker file: N seeded random subsets of
3 to 10, 15 and 20 pairs (and the whole file), each as it is (a warning about the
1-based or swapped reading is a false alarm) and made 1-based or swapped (caught or not).

    python scripts/marker_mistakes.py [--data ../shared/data] [--only cat-dog] [--subsets 200]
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


def marker_files(data: Path) -> dict[str, tuple[Path, Path, Path]]:
    """:func:`pairs` and the other marker files of the same meshes."""
    out = pairs(data)
    for name, other in (("cat-dog", data / "lowpoly" / "markers.txt"),
                        ("horse-camel", data / "sumner" / "horse-camel.cons")):
        if name in out and other.is_file():
            out[f"{name} ({other.suffix[1:]})"] = (*out[name][:2], other)
    return out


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


def in_range(M: np.ndarray, n_s: int, n_t: int) -> bool:
    return bool(len(M) >= 3 and M[:, 0].max() < n_s and M[:, 1].max() < n_t)


def kinds_found(src, tgt, M: np.ndarray, **options) -> set[str]:
    """The kinds of :func:`deftransfer.diagnostics.marker_findings` on these markers."""
    return {f.kind for f in diagnostics.marker_findings(
        V_source=src.V, F_source=src.F, V_target=tgt.V, F_target=tgt.F, markers=M, **options)}


def subsets_table(files: dict[str, tuple[Path, Path, Path]], trials: int,
                  sizes: tuple[int, ...] = (3, 4, 5, 6, 7, 8, 9, 10, 15, 20)) -> None:
    """False alarms and detections of the 1-based and swapped checks on small files.

    Each row: ``trials`` seeded random subsets of that many pairs (the whole file once).
    As they are, a 1-based or swapped warning is a false alarm ("any": any warning, the
    outliers' included); made 1-based (1 added) or swapped, it is a detection, and the
    note "too few pairs to check" the answer below the required count. A mistake is
    made only on subsets that stay in range with it (the whole file: without the pairs
    that fall out of range). Then the same over all files, by size.
    """
    notes = set(diagnostics.NOTES)
    total: dict[int, np.ndarray] = {}
    print("| file | pairs | correct: 1-based / swapped / any warning | correct: note "
          "| made 1-based: caught / noted | swapped: caught / noted |")
    print("|---|---|---|---|---|---|")

    def rate(a, b):
        return f"{100 * a / b:.0f} %" if b else "-"

    def row(label, k, c):
        # c: runs, false 1-based, false swapped, any warning, notes,
        #    1-based made, caught, noted, swapped made, caught, noted
        print(f"| {label} | {k} | {rate(c[1], c[0])} / {rate(c[2], c[0])} / "
              f"{rate(c[3], c[0])} | {rate(c[4], c[0])} | {rate(c[6], c[5])} / "
              f"{rate(c[7], c[5])} | {rate(c[9], c[8])} / {rate(c[10], c[8])} |", flush=True)

    for name, (s, t, m) in files.items():
        src, tgt = read_obj(s), read_obj(t)
        M = read_markers(m)
        n_s, n_t = len(src.V), len(tgt.V)
        rng = np.random.default_rng(0)
        for k in [k for k in sizes if k < len(M)] + [len(M)]:
            c = np.zeros(11, np.int64)
            for _ in range(trials if k < len(M) else 1):
                S = M[rng.choice(len(M), k, replace=False)] if k < len(M) else M
                good = kinds_found(src, tgt, S)
                c[:5] += [1, "one-based" in good, "swapped" in good, bool(good - notes),
                          bool(good & notes)]
                for at, kind, W in ((5, "one-based", S + 1), (8, "swapped", S[:, ::-1])):
                    if k == len(M):
                        W = W[(W[:, 0] < n_s) & (W[:, 1] < n_t)]
                    if in_range(W, n_s, n_t):
                        bad = kinds_found(src, tgt, W)
                        c[at:at + 3] += [1, kind in bad, bool(bad & notes)]
            key = k if k < len(M) else 0
            total[key] = total.get(key, 0) + c
            row(name, f"{k}{'' if k < len(M) else ' (all)'}", c)
    for k in sorted(total, key=lambda k: k or np.inf):
        row("all files", k or "all", total[k])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    parser.add_argument("--only", help="one pair: demo, cat-dog, cat-lion or horse-camel")
    parser.add_argument("--subsets", type=int, metavar="N",
                        help="N random subsets of 3 to 10, 15 and 20 pairs of every file")
    args = parser.parse_args()
    if args.subsets:
        files = marker_files(Path(args.data))
        subsets_table({k: v for k, v in files.items()
                       if not args.only or k.split(" ")[0] == args.only}, args.subsets)
        return 0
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

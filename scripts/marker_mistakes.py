"""Make the common marker mistakes on real pairs and show what deftransfer says about each.

For every pair (the demo, and the reference data when ../shared/data is there) and
every mistake: the warnings of the marker checks (``deftransfer.diagnostics``), the
fraction of target triangles left without a partner, and how far the deformed
source stays from the target (mean and 95th percentile, % of the target's size).
The thresholds in ``deftransfer/settings.py`` were set from this table.

``--mirror N``: left-right mix-ups instead, on every marker file: 1, 3 and several
pairs with their targets mirrored (``deftransfer.symmetry``), near the plane (1 to
3 % of the size) or far from it (4 % or more), N seeded draws each; the unmodified
file, N random subsets of each size and subsets with one pair mirrored; the check's
time, with the search for the planes.

``--subsets N``: small files instead, on every marker file: N seeded random subsets of
3 to 10, 15 and 20 pairs (and the whole file), each as it is (a warning about the
1-based or swapped reading is a false alarm) and made 1-based or swapped (caught or not).

    python scripts/marker_mistakes.py [--data ../shared/data] [--only cat-dog]
        [--subsets 200 | --mirror 50]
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
from deftransfer.geometry import surface_size  # noqa: E402
from deftransfer.io import read_markers, read_obj  # noqa: E402
from deftransfer.symmetry import SYMMETRY_TOLERANCE, mirror_symmetry  # noqa: E402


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
        # Found once (the check would find the same planes for each file).
        planes = (mirror_symmetry(src.V), mirror_symmetry(tgt.V))
        rng = np.random.default_rng(0)
        for k in [k for k in sizes if k < len(M)] + [len(M)]:
            c = np.zeros(11, np.int64)
            for _ in range(trials if k < len(M) else 1):
                S = M[rng.choice(len(M), k, replace=False)] if k < len(M) else M
                good = kinds_found(src, tgt, S, symmetries=planes)
                c[:5] += [1, "one-based" in good, "swapped" in good, bool(good - notes),
                          bool(good & notes)]
                for at, kind, W in ((5, "one-based", S + 1), (8, "swapped", S[:, ::-1])):
                    if k == len(M):
                        W = W[(W[:, 0] < n_s) & (W[:, 1] < n_t)]
                    if in_range(W, n_s, n_t):
                        bad = kinds_found(src, tgt, W, symmetries=planes)
                        c[at:at + 3] += [1, kind in bad, bool(bad & notes)]
            key = k if k < len(M) else 0
            total[key] = total.get(key, 0) + c
            row(name, f"{k}{'' if k < len(M) else ' (all)'}", c)
    for k in sorted(total, key=lambda k: k or np.inf):
        row("all files", k or "all", total[k])


def best_time(f, runs: int = 3) -> float:
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return min(times)


def mirror_table(files: dict[str, tuple[Path, Path, Path]], trials: int) -> None:
    """Left-right mix-ups made on every file: named or not, and good files quiet."""
    print("| file | mirrored pairs | named left-right | its mirror vertex the original "
          "| other pairs named | also outliers | before: outliers |")
    print("|---|---|---|---|---|---|---|")
    quiet = [mirror_rows(name, *paths, trials) for name, paths in files.items()]
    print()
    print("| file | left-right on good files: whole file, subsets of 3 to 10 / 15 / 20 pairs "
          "| one far pair mirrored in a subset of 5 / 10 / 20: named | checks (planes; full "
          "search) |")
    print("|---|---|---|---|")
    for name, alarms, t_check, t_fast, t_full in quiet:
        whole = alarms[max(alarms)]
        small = [alarms[k] for k in alarms if k <= 10]
        rest = [alarms[k] for k in (15, 20) if k in alarms and k != max(alarms)]
        text = f"{whole[0]} / {sum(a[0] for a in small)} of {sum(a[1] for a in small)}"
        text += "".join(f" / {a[0]} of {a[1]}" for a in rest)
        named = " / ".join(f"{100 * alarms[k][2] / alarms[k][3]:.0f} %"
                           if k in alarms and alarms[k][3] else "-" for k in (5, 10, 20))
        print(f"| {name} | {text} | {named} | {1e3 * t_check:.0f} ms ({1e3 * t_fast:.0f} ms; "
              f"{1e3 * t_full:.0f} ms) |", flush=True)


def mirror_rows(name: str, s: Path, t: Path, m: Path, trials: int):
    """One file's rows of :func:`mirror_table`; returns its good-file figures and times."""
    src, tgt = read_obj(s), read_obj(t)
    M = read_markers(m)
    planes = (mirror_symmetry(src.V), mirror_symmetry(tgt.V))
    sym_s, sym_t = planes
    size_t = surface_size(tgt.V, tgt.F)
    side = np.minimum(
        np.abs((src.V[M[:, 0]] - sym_s.point) @ sym_s.normal) / surface_size(src.V, src.F),
        np.abs((tgt.V[M[:, 1]] - sym_t.point) @ sym_t.normal) / size_t)
    bands = {"near": np.flatnonzero((side >= 0.01) & (side < 0.03)),
             "far": np.flatnonzero(side >= 0.04)}
    rng = np.random.default_rng(0)

    def check(W):
        return diagnostics.marker_findings(V_source=src.V, F_source=src.F, V_target=tgt.V,
                                           F_target=tgt.F, markers=W, symmetries=planes)

    for band, where in bands.items():
        for count in sorted({1, 3, min(len(where), max(5, len(M) // 6))}):
            if count > len(where):
                continue
            c = np.zeros(6, np.int64)  # mirrored, named, original, others, outliers, before
            for _ in range(trials):
                ks = rng.choice(where, count, replace=False)
                W = M.copy()
                W[ks, 1] = sym_t.mirror[M[ks, 1]]
                found = check(W)
                named = {}
                for f in found:
                    if f.kind == "left-right":
                        k = int(f.message.split("[", 1)[1].split("]", 1)[0])
                        named[k] = int(f.message.split("mirror vertex ", 1)[1].split()[0])
                outliers = diagnostics.marker_fit(V_source=src.V, V_target=tgt.V,
                                                  markers=W, size=size_t).outliers
                told = " ".join(f.message for f in found if f.kind == "outlier")
                c += [count, sum(k in named for k in ks),
                      sum(named.get(k) == M[k, 1] for k in ks),
                      sum(k not in ks for k in named),
                      sum(f"markers[{k}] " in told for k in ks), np.isin(ks, outliers).sum()]
            pct = [f"{100 * x / c[0]:.0f} %" for x in c[1:3]]
            print(f"| {name} | {count} {band} | {pct[0]} | {pct[1]} | {c[3]} | "
                  f"{100 * c[4] / c[0]:.0f} % | {100 * c[5] / c[0]:.0f} % |", flush=True)
    # Good files: the whole file, random subsets; and one far pair mirrored in subsets.
    alarms = {}
    for k in (3, 4, 5, 6, 7, 8, 9, 10, 15, 20, len(M)):
        if k > len(M):
            continue
        runs = trials if k < len(M) else 1
        bad = caught = made = 0
        for _ in range(runs):
            S = rng.choice(len(M), k, replace=False) if k < len(M) else np.arange(len(M))
            bad += any(f.kind == "left-right" for f in check(M[S]))
            far = np.flatnonzero(np.isin(S, bands["far"]))  # positions in the subset
            if len(far):
                W = M[S]
                W[far[0], 1] = sym_t.mirror[W[far[0], 1]]
                made += 1
                caught += any(f.kind == "left-right" and f.message.startswith(
                    f"markers[{far[0]}] ") for f in check(W))
        alarms[k] = (bad, runs, caught, made)
    t_check = best_time(lambda: diagnostics.marker_findings(
        V_source=src.V, F_source=src.F, V_target=tgt.V, F_target=tgt.F, markers=M))
    t_fast = best_time(lambda: [mirror_symmetry(V, good_enough=SYMMETRY_TOLERANCE / 2)
                                for V in (src.V, tgt.V)])
    t_full = best_time(lambda: [mirror_symmetry(V) for V in (src.V, tgt.V)])
    return name, alarms, t_check, t_fast, t_full


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    parser.add_argument("--only", help="one pair: demo, cat-dog, cat-lion or horse-camel")
    parser.add_argument("--subsets", type=int, metavar="N",
                        help="N random subsets of 3 to 10, 15 and 20 pairs of every file")
    parser.add_argument("--mirror", type=int, metavar="N",
                        help="N draws of each left-right mix-up on every file")
    args = parser.parse_args()
    if args.mirror:
        files = marker_files(Path(args.data))
        mirror_table({k: v for k, v in files.items()
                      if not args.only or k.split(" ")[0] == args.only}, args.mirror)
        return 0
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

"""Where a correspondence's time goes, stage by stage, for a --scale case (bench.py).

    python scripts/profile_correspond.py [--case 1|2|3|4] [--solver auto] [--data ../shared/data]

Runs :func:`deftransfer.correspond` in process on a scale case (case 4: the 269k-triangle
horse onto the camel) and prints the seconds spent in each stage: building the energy,
the closest-point searches, the numeric factorisations and the solves (through
:class:`deftransfer.linalg.Factor`), the matching, and the peak memory. One BLAS thread.
The stages are timed by wrapping the library's functions for this process only.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402
from pathlib import Path  # noqa: E402

from deftransfer import Settings, correspond, correspondence, deformation, linalg  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench import scale_case  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SPENT: dict[str, float] = defaultdict(float)


def timed(owner, name: str, label: str) -> None:
    """Replace ``owner.name`` by a version that adds its seconds to ``SPENT[label]``
    (the outermost call only: closest_valid_points calls itself for the points it lost)."""
    original = getattr(owner, name)
    depth = [0]

    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        depth[0] += 1
        try:
            return original(*args, **kwargs)
        finally:
            depth[0] -= 1
            if depth[0] == 0:
                SPENT[label] += time.perf_counter() - t0

    setattr(owner, name, wrapper)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--case", type=int, default=4, choices=(1, 2, 3, 4))
    parser.add_argument("--solver", default="auto")
    args = parser.parse_args()
    Vs, Fs, _, Vt, Ft, markers = scale_case(args.data, args.case)
    timed(deformation, "correspondence_energy", "energy (E_S + E_I)")
    timed(deformation, "closest_valid_points", "closest-point searches")
    timed(correspondence, "match_triangles", "matching")
    timed(linalg.Factor, "_factorise", "numeric factorisations")
    timed(linalg.Factor, "solve", "solves")
    t0 = time.perf_counter()
    corr = correspond(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers,
                      settings=Settings(solver=args.solver))
    total = time.perf_counter() - t0
    print(f"case {args.case}: {len(Fs)} -> {len(Ft)} triangles, backend "
          f"{corr.stats['backend']}, {len(corr.settings.w_closest)} steps: {total:.1f} s")
    for label, seconds in SPENT.items():
        print(f"  {label:<24} {seconds:6.2f} s  {100 * seconds / total:4.0f} %")
    rest = total - sum(SPENT.values())
    print(f"  {'the rest':<24} {rest:6.2f} s  {100 * rest / total:4.0f} %")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"  peak memory {peak:.0f} MiB (the case's meshes included)")


if __name__ == "__main__":
    main()

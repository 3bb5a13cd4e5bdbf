"""Measure warm-started PCG for the later closest-point steps of the correspondence.

    python scripts/warm_start.py [--data ../shared/data] [--case horse|cat|demo|scale4]
                                 [--solver splu-metis] [--repeat 3]

Runs :func:`deftransfer.correspond` with ``warm_start=False`` (a numeric factorisation
per closest-point step) and ``warm_start=True`` (a step whose weight is at most
``settings.WARM_START_RATIO`` times the last factorised one is solved by conjugate
gradients preconditioned with that factorisation, from the previous solution),
interleaved, best of ``--repeat``. Prints wall and process CPU time, the PCG
iterations per step, and how far the results are apart (deformed source, in units of
the target's bounding-box diagonal; matched pairs).
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from deftransfer import Settings, correspond  # noqa: E402
from deftransfer.geometry import bbox_diagonal  # noqa: E402
from deftransfer.io import read_config, read_obj  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench import scale_case  # noqa: E402

CONFIGS = {"horse": "sumner/markers-horse-camel.yml", "cat": "sumner/markers-cat-lion.yml"}


def load(case: str, data: Path):
    if case == "scale4":
        Vs, Fs, _, Vt, Ft, markers = scale_case(data, 4)
        return Vs, Fs, Vt, Ft, markers
    if case == "demo":
        path = HERE.parent / "deftransfer" / "demo" / "demo.yaml"
    else:
        path = data / CONFIGS[case]
    config = read_config(path)
    s, t = read_obj(config.source_reference), read_obj(config.target_reference)
    return s.V, s.F, t.V, t.F, config.markers


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=HERE.parent.parent / "shared" / "data")
    parser.add_argument("--case", default="horse", choices=("horse", "cat", "demo", "scale4"))
    parser.add_argument("--solver", default="splu-metis")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    Vs, Fs, Vt, Ft, markers = load(args.case, args.data)
    kw = dict(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers,
              settings=Settings(solver=args.solver))
    times: dict[bool, list[tuple[float, float, float]]] = {False: [], True: []}
    result = {}
    for _ in range(args.repeat):
        for warm in (False, True):
            t0, c0 = time.perf_counter(), time.process_time()
            result[warm] = correspond(**kw, warm_start=warm)
            times[warm].append((time.perf_counter() - t0, time.process_time() - c0,
                                result[warm].timings["factorisations"]))
    exact, warm = result[False], result[True]
    apart = np.linalg.norm(warm.V_source_deformed - exact.V_source_deformed, axis=1).max()
    same = exact.pairs.shape == warm.pairs.shape and bool((exact.pairs == warm.pairs).all())
    print(f"case {args.case}: {len(Fs)} -> {len(Ft)} triangles, backend "
          f"{exact.stats['backend']}, best of {args.repeat}, interleaved")
    for flag, name in ((False, "every step factorised"), (True, "warm-started PCG")):
        wall, cpu, solves = (min(r[i] for r in times[flag]) for i in range(3))
        print(f"  {name:22s} {wall:7.2f} s (CPU {cpu:7.2f} s); factorisations and solves "
              f"{solves:.2f} s")
    print(f"  PCG iterations per step: {warm.stats['pcg_iterations']}")
    print(f"  deformed source apart by {apart / bbox_diagonal(Vt):.1e} of the target's bbox "
          f"diagonal; pairs {'identical' if same else 'DIFFER'} "
          f"({len(exact.pairs)} vs {len(warm.pairs)})")


if __name__ == "__main__":
    main()

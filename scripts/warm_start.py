"""Measure warm-started PCG for the later closest-point steps of the correspondence.

    python scripts/warm_start.py [--data ../shared/data] [--case horse|cat|scale4]
                                 [--exact 2,4] [--rtol 1e-10]

Between closest-point iterations only the diagonal of the correspondence matrix
changes. This runs :func:`deftransfer.correspond` twice: as it is (a numeric
factorisation per step), and with the factorisation refreshed only at the steps in
``--exact`` (0-based; step 0 always), every other step solved by conjugate gradients
preconditioned with the last factorisation and started from the previous solution.
It prints the time, the factorisations done, the CG iterations per step and how far
the results are apart (deformed source, in units of the target's size; matched pairs).
A measurement for the lead to decide on, not part of the library.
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

import deftransfer.correspondence as correspondence  # noqa: E402
from deftransfer import Settings, correspond  # noqa: E402
from deftransfer.geometry import bbox_diagonal  # noqa: E402
from deftransfer.io import read_config, read_obj  # noqa: E402
from deftransfer.linalg import FixedSolver  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench import scale_case  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


class WarmStartSolver(FixedSolver):
    """FixedSolver that refactorises only at chosen steps and solves the others by
    PCG (the stale factorisation as preconditioner, the previous solution as start)."""

    exact_steps: set[int] = {0}
    rtol = 1e-10
    log: list = []

    def __init__(self, *args, **kwargs) -> None:
        self.step = 0
        self.diagonal = kwargs.get("diagonal")
        self.previous = None
        super().__init__(*args, **kwargs)

    def refactor(self, diagonal=None) -> None:
        if self.factor is None or self.step in self.exact_steps:
            super().refactor(diagonal)
        self.diagonal = diagonal

    def solve(self, rhs, values=None):
        step = self.step
        self.step += 1
        if step in self.exact_steps or self.previous is None:
            X = super().solve(rhs, values)
            self.log.append((step, "factorised", 0))
            self.previous = X
            return X
        A = self._Q_ff.copy()
        if self.diagonal is not None:
            A.data[self._diag] += np.asarray(self.diagonal, np.float64)[self.free]
        b = np.asarray(rhs, np.float64)[self.free]
        if len(self.known):
            b = b - self._Q_fk @ np.asarray(values, np.float64)
        x = self.previous[self.free].copy()
        r = b - A @ x
        z = self.factor.solve(r)
        p = z.copy()
        rz = (r * z).sum(axis=0)
        norm_b = np.linalg.norm(b, axis=0)
        iterations = 0
        while (np.linalg.norm(r, axis=0) > self.rtol * norm_b).any() and iterations < 200:
            Ap = A @ p
            alpha = rz / np.maximum((p * Ap).sum(axis=0), 1e-300)
            x += alpha * p
            r -= alpha * Ap
            z = self.factor.solve(r)
            rz_new = (r * z).sum(axis=0)
            p = z + (rz_new / np.maximum(rz, 1e-300)) * p
            rz = rz_new
            iterations += 1
        self.log.append((step, "pcg", iterations))
        X = np.zeros(np.shape(rhs))
        X[self.free] = x
        if len(self.known):
            X[self.known] = values
        self.previous = X
        return X


def load(case: str, data: Path):
    if case == "scale4":
        Vs, Fs, _, Vt, Ft, markers = scale_case(data, 4)
        return Vs, Fs, Vt, Ft, markers
    name = {"horse": "markers-horse-camel.yml", "cat": "markers-cat-lion.yml"}[case]
    config = read_config(data / "sumner" / name)
    s, t = read_obj(config.source_reference), read_obj(config.target_reference)
    return s.V, s.F, t.V, t.F, config.markers


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--case", default="horse", choices=("horse", "cat", "scale4"))
    parser.add_argument("--exact", default="", help="steps (0-based) refactorised besides 0")
    parser.add_argument("--rtol", type=float, default=1e-10)
    parser.add_argument("--solver", default="auto")
    args = parser.parse_args()
    Vs, Fs, Vt, Ft, markers = load(args.case, args.data)
    settings = Settings(solver=args.solver)
    kw = dict(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers,
              settings=settings)
    t0 = time.perf_counter()
    exact = correspond(**kw)
    t_exact = time.perf_counter() - t0

    WarmStartSolver.exact_steps = {0, *(int(s) for s in args.exact.split(",") if s)}
    WarmStartSolver.rtol = args.rtol
    correspondence.FixedSolver = WarmStartSolver
    t0 = time.perf_counter()
    warm = correspond(**kw)
    t_warm = time.perf_counter() - t0

    size = bbox_diagonal(Vt)
    apart = np.linalg.norm(warm.V_source_deformed - exact.V_source_deformed, axis=1).max()
    same = (len(warm.pairs) == len(exact.pairs)
            and bool((warm.pairs == exact.pairs).all()))
    print(f"case {args.case}: {len(Fs)} -> {len(Ft)} triangles, backend "
          f"{exact.stats['backend']}, exact steps {sorted(WarmStartSolver.exact_steps)}, "
          f"rtol {args.rtol:g}")
    print(f"  every step factorised: {t_exact:.2f} s (factorisations "
          f"{exact.timings['factorisations']:.2f} s)")
    print(f"  warm-started PCG:      {t_warm:.2f} s "
          f"(solves {warm.timings['factorisations']:.2f} s)")
    print("  steps: " + ", ".join(f"{s}:{kind}{f'({n} it)' if n else ''}"
                                  for s, kind, n in WarmStartSolver.log))
    print(f"  deformed source apart by {apart / size:.2e} of the target's bbox diagonal; "
          f"pairs {'identical' if same else 'DIFFER'} "
          f"({len(exact.pairs)} vs {len(warm.pairs)})")


if __name__ == "__main__":
    main()

"""Measure wheel backends that deftransfer does not ship against SuperLU-on-METIS.

    python scripts/bench_wheels.py [--backends splu-metis,cvxopt,pardiso,...]
                                   [--matrices 0,2,3] [--repeat 3]

Run it in a separate virtual environment with the candidates installed, e.g.
``python -m venv /tmp/vsolv && /tmp/vsolv/bin/pip install -e . pypardiso
sksparse-minimal cvxopt``. It captures the matrices deftransfer factorises (see
bench_solvers.py: the 16.8k-triangle horse's correspondence, 25k unknowns; the
701k-triangle camel's transfer, 350k; the 269k-triangle horse's correspondence, 404k),
then times every backend on each, interleaved (round 1 of every backend, then round 2,
...), each run in its own process: the first factorisation (ordering and analysis
included), a refactorisation with new values on the same pattern (what every
closest-point step does), and a solve with 9 right-hand sides. Wall and process CPU
time, best of ``--repeat``; extra peak memory (max RSS); and how far each backend's
solution is from the first backend's (max |X - X_ref| / max |X_ref|). One thread for
every library (OMP/OpenBLAS/MKL), as deftransfer's benchmarks use.

The candidates that are not deftransfer backends (adapters here only; ``pardiso``, MKL
PARDISO through pypardiso, was one and is now linalg's):
``sksparse-minimal``  CHOLMOD in a wheel (a fork of cholespy); no refactorisation, so each
              matrix is analysed anew.
``mumps``     MUMPS through python-mumps (an sdist: needs a system MUMPS, e.g. Debian's
              libmumps-seq-dev; skipped when absent), LDLᵀ, SCOTCH ordering.
Any name of deftransfer's linalg.BACKENDS is timed through linalg.Factor.
"""

from __future__ import annotations

import argparse
import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402

from deftransfer import linalg  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_solvers import MATRICES, child  # noqa: E402


class SksparseMinimal:
    def __init__(self, M: sp.csc_matrix) -> None:
        self._pattern, self._shape = (M.indices, M.indptr), M.shape

    def factorise(self, data: np.ndarray) -> None:
        from sksparse_minimal import SparseCholesky

        self._factor = None
        self._factor = SparseCholesky(sp.csc_matrix((data, *self._pattern), shape=self._shape))

    def solve(self, B: np.ndarray) -> np.ndarray:
        return self._factor.solve_A(np.ascontiguousarray(B))


class Mumps:
    def __init__(self, M: sp.csc_matrix) -> None:
        import mumps

        self._pattern, self._shape = (M.indices, M.indptr), M.shape
        self._context = mumps.Context()
        self._analysed = False

    def factorise(self, data: np.ndarray) -> None:
        # LDL^T of a symmetric matrix (its upper triangle); nested dissection by SCOTCH
        # (Debian's MUMPS has no METIS).
        self._context.set_matrix(sp.csc_matrix((data, *self._pattern), shape=self._shape),
                                 symmetric=True)
        self._context.factor(ordering="scotch", reuse_analysis=self._analysed)
        self._analysed = True

    def solve(self, B: np.ndarray) -> np.ndarray:
        return self._context.solve(B)


class Linalg:
    def __init__(self, M: sp.csc_matrix, backend: str) -> None:
        self._M, self._backend, self._factor = M, backend, None

    def factorise(self, data: np.ndarray) -> None:
        M = sp.csc_matrix((data, self._M.indices, self._M.indptr), shape=self._M.shape)
        if self._factor is None:
            self._factor = linalg.Factor(M, self._backend)
        else:
            self._factor.refactor(M)

    def solve(self, B: np.ndarray) -> np.ndarray:
        return self._factor.solve(B)


CANDIDATES = {"sksparse-minimal": SksparseMinimal, "mumps": Mumps}
MODULES = {"sksparse-minimal": "sksparse_minimal", "mumps": "mumps"}


def available(name: str) -> bool:
    import importlib.util

    if name in MODULES:
        return importlib.util.find_spec(MODULES[name]) is not None
    return name in linalg.BACKENDS and linalg.backend_available(name)


def clocks() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def time_backend(matrix: Path, backend: str, out: Path) -> dict:
    M = sp.load_npz(matrix).tocsc()
    M.sort_indices()
    n = M.shape[0]
    # New values on the same pattern, as a closest-point step makes them.
    M2 = (M + sp.diags(np.random.default_rng(0).random(n) * M.diagonal().mean())).tocsc()
    M2.sort_indices()
    assert np.array_equal(M2.indices, M.indices)
    B = np.random.default_rng(1).standard_normal((n, 9))
    impl = CANDIDATES[backend](M) if backend in CANDIDATES else Linalg(M, backend)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    c0 = clocks()
    impl.factorise(M.data)
    c1 = clocks()
    impl.factorise(M2.data)
    c2 = clocks()
    X = impl.solve(B)
    c3 = clocks()
    peak = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    np.save(out, X)
    residual = float(np.abs(M2 @ X - B).max() / np.abs(B).max())
    phases = {}
    for name, a, b in (("first", c0, c1), ("refactor", c1, c2), ("solve", c2, c3)):
        phases[name] = [b[0] - a[0], b[1] - a[1]]
    return {"n": n, **phases, "peak": peak, "residual": residual}


def capture(data: Path, case: int, which: str, path: Path, timeout: float) -> None:
    cmd = [sys.executable, str(HERE / "bench_solvers.py"), "--data", str(data), "--capture",
           str(case), which, str(path)]
    subprocess.run(cmd, check=True, timeout=timeout, capture_output=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=HERE.parent.parent / "shared" / "data")
    parser.add_argument("--backends", default="splu-metis,cvxopt,pardiso,sksparse-minimal,mumps")
    parser.add_argument("--matrices", default="0,2,3", help="indices into bench_solvers' list")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--timeout", type=float, default=600)
    parser.add_argument("--keep", type=Path, help="folder for the captured matrices (reused)")
    parser.add_argument("--time", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.time:
        return print(json.dumps(time_backend(Path(args.time[0]), args.time[1],
                                             Path(args.time[2]))))
    backends = [b for b in args.backends.split(",") if available(b)]
    skipped = [b for b in args.backends.split(",") if b not in backends]
    print(f"backends {', '.join(backends)}; not installed: {', '.join(skipped) or 'none'}; "
          f"best of {args.repeat}, interleaved; wall (process CPU)")
    print("| matrix | unknowns | backend | first factorisation | refactorisation | "
          "solve, 9 right-hand sides | extra peak memory | apart from " + backends[0] + " |")
    print("|---|---|---|---|---|---|---|---|", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for index in args.matrices.split(","):
            name = list(MATRICES)[int(index)]
            case, which = MATRICES[name]
            path = folder / f"{case}-{which}.npz"
            if not path.exists():
                capture(args.data, case, which, path, args.timeout)
            runs: dict[str, list[dict]] = {b: [] for b in backends}
            for _ in range(args.repeat):
                for backend in backends:
                    runs[backend].append(child(["--time", str(path), backend,
                                                str(Path(tmp) / f"{backend}.npy")],
                                               args.timeout, __file__))
            reference = np.load(Path(tmp) / f"{backends[0]}.npy") \
                if "failed" not in runs[backends[0]][-1] else None
            for backend in backends:
                ok = [r for r in runs[backend] if "failed" not in r]
                if not ok:
                    print(f"| {name} | | {backend} | {runs[backend][0]['failed']} | | | | |")
                    continue
                apart = ""
                if reference is not None:
                    X = np.load(Path(tmp) / f"{backend}.npy")
                    apart = f"{np.abs(X - reference).max() / np.abs(reference).max():.1e}"
                cells = []
                for phase in ("first", "refactor", "solve"):
                    best = min(ok, key=lambda r, p=phase: r[p][0])[phase]
                    cells.append(f"{best[0]:.2f} s ({best[1]:.2f} s)")
                peak = min(r["peak"] for r in ok)
                assert max(r["residual"] for r in ok) < 1e-9, (backend, ok)
                print(f"| {name} | {ok[0]['n']:,} | {backend} | {' | '.join(cells)} | "
                      f"{peak:.0f} MiB | {apart} |", flush=True)


if __name__ == "__main__":
    main()

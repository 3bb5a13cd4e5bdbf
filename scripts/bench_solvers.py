"""Compare the solver backends on the matrices of the scale cases (see bench.py --scale).

    python scripts/bench_solvers.py [--solvers splu-metis,qdldl,...] [--timeout 300]

Captures the matrices deftransfer factorises (the correspondence matrix of the horse
and of the 269k-triangle horse, the transfer matrix of the camel and of the
701k-triangle camel), then times each backend on each in its own process: the first
factorisation (ordering and analysis included), a refactorisation with new values on
the same pattern (what every closest-point iteration does), a solve with 9 right-hand
sides (3 poses), and the extra peak memory. One BLAS thread.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import json  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402

from deftransfer import Settings, Transfer, correspond, linalg  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench import scale_case  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

#: name -> (scale case, which matrix)
MATRICES = {
    "correspondence, horse (16.8k triangles)": (1, "correspond"),
    "transfer, camel (43.8k triangles)": (1, "transfer"),
    "transfer, camel x16 (701k triangles)": (3, "transfer"),
    "correspondence, horse x16 (269k triangles)": (4, "correspond"),
}
BACKENDS = [b for b in linalg.BACKENDS if b != "auto"]


class _Captured(Exception):
    pass


def capture(data: Path, case: int, which: str, out: Path) -> None:
    """Save the first matrix the correspondence (or the transfer) factorises."""
    original = linalg.Factor

    class Recording(original):
        armed = which == "correspond"

        def __init__(self, M, backend="auto", **kwargs):
            if Recording.armed:
                sp.save_npz(out, sp.csc_matrix(M))
                raise _Captured
            super().__init__(M, backend, **kwargs)

    linalg.Factor = Recording
    Vs, Fs, _, Vt, Ft, markers = scale_case(data, case)
    try:
        corr = correspond(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=markers,
                          settings=Settings(solver="splu-metis"))
        Recording.armed = True
        Transfer(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, pairs=corr.pairs,
                 markers=markers, solver="splu-metis")
    except _Captured:
        return
    raise SystemExit("no matrix captured")


def time_backend(matrix: Path, backend: str) -> dict:
    M = sp.load_npz(matrix).tocsc()
    n = M.shape[0]
    # New values on the same pattern, as a closest-point iteration makes them.
    M2 = (M + sp.diags(np.random.default_rng(0).random(n) * M.diagonal().mean())).tocsc()
    B = np.random.default_rng(1).standard_normal((n, 9))
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    factor = linalg.Factor(M, backend)
    t1 = time.perf_counter()
    factor.refactor(M2)
    t2 = time.perf_counter()
    X = factor.solve(B)
    t3 = time.perf_counter()
    peak = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    residual = float(np.abs(M2 @ X - B).max() / np.abs(B).max())
    return {"n": n, "first": t1 - t0, "refactor": t2 - t1, "solve": t3 - t2, "peak": peak,
            "residual": residual}


def child(args: list[str], timeout: float, script: str = __file__) -> dict:
    """Run ``script`` with ``args`` in a fresh process; its last stdout line (JSON), or
    {"failed": why}."""
    proc = subprocess.Popen([sys.executable, script, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        return {"failed": f"> {timeout:.0f} s"}
    if proc.returncode != 0:
        return {"failed": (err.decode().strip().splitlines() or ["failed"])[-1]}
    lines = out.decode().strip().splitlines()
    return json.loads(lines[-1]) if lines else {}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--solvers", default=",".join(BACKENDS))
    parser.add_argument("--matrices", default="0,1,2,3", help="indices into the list above")
    parser.add_argument("--timeout", type=float, default=300)
    parser.add_argument("--capture", nargs=3, help=argparse.SUPPRESS)
    parser.add_argument("--time", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.capture:
        return capture(args.data, int(args.capture[0]), args.capture[1], Path(args.capture[2]))
    if args.time:
        return print(json.dumps(time_backend(Path(args.time[0]), args.time[1])))
    solvers = [s for s in args.solvers.split(",") if linalg.backend_available(s)]
    names = [list(MATRICES)[int(i)] for i in args.matrices.split(",")]
    print("| matrix | unknowns | backend | first factorisation | refactorisation | "
          "solve, 9 right-hand sides | extra peak memory |")
    print("|---|---|---|---|---|---|---|", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            case, which = MATRICES[name]
            path = Path(tmp) / f"{case}-{which}.npz"
            got = child(["--data", str(args.data), "--capture", str(case), which, str(path)],
                        args.timeout)
            if "failed" in got:
                print(f"| {name} | | | capture failed: {got['failed']} | | | |", flush=True)
                continue
            for backend in solvers:
                r = child(["--time", str(path), backend], args.timeout)
                if "failed" in r:
                    print(f"| {name} | | {backend} | {r['failed']} | | | |", flush=True)
                    continue
                assert r["residual"] < 1e-9, r
                print(f"| {name} | {r['n']:,} | {backend} | {r['first']:.2f} s | "
                      f"{r['refactor']:.2f} s | {r['solve']:.2f} s | {r['peak']:.0f} MiB |",
                      flush=True)


if __name__ == "__main__":
    main()

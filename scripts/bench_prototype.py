"""deftransfer beside the minimal prototype (scripts/prototype.py), in the same run.

    python scripts/bench_prototype.py [--config ../shared/data/sumner/markers-horse-camel.yml]
                                      [--rounds 5] [--install default|fast|all]

Whole processes, one BLAS thread (OMP_NUM_THREADS=OPENBLAS_NUM_THREADS=1), OBJ out, no
HTML: the prototype's ``python scripts/prototype.py CONFIG DIR`` against ``deftransfer
run CONFIG --no-html -q --out DIR``, interleaved round by round so that both see the same
load. ``--install default`` runs deftransfer as ``pip install deftransfer`` has it (cvxopt,
scikit-sparse and pypardiso hidden from the process: SciPy's SuperLU, pymetis), ``fast``
as ``pip install "deftransfer[fast]"`` (cvxopt's CHOLMOD), ``all`` with whatever is
installed. Prints each round's wall and CPU seconds (the children's user + system time,
from ``wait4``: the steadier figure on a shared machine), the best and median of each,
and the ratio of the medians of CPU time, deftransfer's over the prototype's.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(os.environ.get("DEFTRANSFER_DATA", ROOT.parent / "shared" / "data"))

#: Modules hidden from deftransfer's process for each ``--install``.
HIDDEN = {"default": ("cvxopt", "sksparse", "pypardiso"), "fast": ("sksparse", "pypardiso"),
          "all": ()}


def hiding(install: str) -> str:
    """Python statements that hide the modules the ``install`` lacks from a process."""
    return "".join(f"sys.modules[{m!r}] = None; " for m in HIDDEN[install])


def deftransfer_argv(install: str, args: list[str]) -> list[str]:
    """``deftransfer ARGS`` as a process of the ``install`` (its hidden modules)."""
    return [sys.executable, "-c", f"import runpy, sys; {hiding(install)}runpy.run_module("
            "'deftransfer', run_name='__main__', alter_sys=True)", *args]


def deftransfer_command(install: str, config: Path, out: Path) -> list[str]:
    return deftransfer_argv(install, ["run", str(config), "--no-html", "-q", "--out", str(out)])


def process_usage(command: list[str], cwd: Path | None = ROOT) -> tuple[float, float, float]:
    """(wall seconds, CPU seconds, peak RSS in MiB) of a process; its failure stops the
    benchmark."""
    t = time.perf_counter()
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            cwd=cwd)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    err = proc.stderr.read().decode()
    proc.stderr.close()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(command[:4])} ... failed:\n{err}")
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024


def timed(command: list[str]) -> tuple[float, float]:
    """(wall, CPU) seconds of a process (:func:`process_usage`)."""
    return process_usage(command)[:2]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=Path,
                        default=DATA / "sumner" / "markers-horse-camel.yml")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--install", choices=sorted(HIDDEN), default="default")
    args = parser.parse_args(argv)
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    os.environ.update(env)
    times: dict[str, list[tuple[float, float]]] = {"prototype": [], "deftransfer": []}
    print(f"load average at the start: {os.getloadavg()[0]:.1f}; {args.config.name}, "
          f"deftransfer as the {args.install} install")
    # Byte-compiled as pip installs it (this machine sets PYTHONDONTWRITEBYTECODE, and a
    # process that compiles deftransfer's modules spends 0.35 s on it).
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(ROOT / "deftransfer")],
                   check=True, env=dict(env, PYTHONDONTWRITEBYTECODE=""))
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            runs = (("prototype", [sys.executable, str(ROOT / "scripts" / "prototype.py"),
                                   str(args.config), f"{tmp}/p{r}"]),
                    ("deftransfer", deftransfer_command(args.install, args.config,
                                                        Path(f"{tmp}/d{r}"))))
            for name, command in runs if r % 2 == 0 else runs[::-1]:
                times[name].append(timed(command))
                wall, cpu = times[name][-1]
                print(f"round {r + 1} {name}: {wall:.2f} s wall, {cpu:.2f} s CPU", flush=True)
    for name, got in times.items():
        walls, cpus = zip(*got, strict=True)
        print(f"{name}: wall best {min(walls):.2f} median {statistics.median(walls):.2f} s; "
              f"CPU best {min(cpus):.2f} median {statistics.median(cpus):.2f} s")
    ratio = (statistics.median(c for _, c in times["deftransfer"])
             / statistics.median(c for _, c in times["prototype"]))
    print(f"deftransfer / prototype, median CPU: {ratio:.2f}; load average at the end: "
          f"{os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Start-up of the CLI: CPU time and what each command imports.

For ``--version``, ``--help``, ``correspond --help`` and a real ``correspond`` and
``transfer`` (the low-poly cat onto the dog, five poses, ``--no-html``, and the transfer
again with its pages), whole
processes: CPU time (user + sys, the kernel's accounting of the finished child) best
and median of ``--runs``, and, from one more run that lists ``sys.modules`` at exit,
how many modules it imported and whether NumPy, SciPy (its submodules), plotly and
the web code were among them. ``python -c pass`` is the floor every process pays.

    python scripts/bench_startup.py [--data ../shared/data] [--runs 7] [--checkout DIR]

``--checkout``: the deftransfer source tree to run (default this one; another
worktree, such as main's, for the figures before a change).

The machine is shared: quote the best figures and the load (printed first).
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

#: Runs ``python -m deftransfer ARGS`` and prints, at exit, the modules it imported.
PROBE = (
    "import atexit, pathlib, runpy, sys\n"
    "listing = pathlib.Path(sys.argv[1])\n"
    "atexit.register(lambda: listing.write_text('\\n'.join(sorted(sys.modules))))\n"
    "sys.argv = ['deftransfer', *sys.argv[2:]]\n"
    "runpy.run_module('deftransfer', run_name='__main__', alter_sys=True)\n"
)


def cpu_seconds(command: list[str], checkout: Path) -> tuple[float, float]:
    """(CPU, wall) seconds of one run of ``command`` as a child process in ``checkout``."""
    t0 = time.perf_counter()
    child = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             cwd=checkout)
    _, status, usage = os.wait4(child.pid, 0)
    wall = time.perf_counter() - t0
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode != 0:
        raise SystemExit(f"{' '.join(command)}: exit status {child.returncode}")
    return usage.ru_utime + usage.ru_stime, wall


def imported(args: list[str], tmp: Path, checkout: Path) -> list[str]:
    listing = tmp / "modules.txt"
    subprocess.run([sys.executable, "-c", PROBE, str(listing), *args], check=True, cwd=checkout,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return listing.read_text().split()


def summary(modules: list[str]) -> str:
    names = set(modules)
    scipy = sorted({m.split(".")[1] for m in names if m.startswith("scipy.")
                    and not m.split(".")[1].startswith("_")})
    web = sorted(m.split(".")[2] for m in names if m.startswith("deftransfer.web."))
    parts = [f"numpy {'yes' if 'numpy' in names else 'no'}",
             f"scipy {'(' + ', '.join(scipy) + ')' if scipy else 'no'}",
             f"plotly {'yes' if 'plotly' in names else 'no'}",
             "web " + ("(" + ", ".join(web) + ")" if web else "no")]
    return "; ".join(parts)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=os.environ.get("DEFTRANSFER_DATA",
                                                          ROOT.parent / "shared" / "data"))
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--checkout", type=Path, default=ROOT)
    args = parser.parse_args()
    low = Path(args.data) / "lowpoly"
    cat, dog = low / "cat" / "cat_reference.obj", low / "dog" / "dog_reference.obj"
    poses = sorted((low / "cat" / "animation").glob("*.obj"))[:5]
    print(f"{args.checkout.resolve()}: load average {os.getloadavg()[0]:.1f}, "
          f"{args.runs} runs each")
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        out = tmp / "out"
        cases: dict[str, list[str] | None] = {
            "python -c pass": None,
            "--version": ["--version"],
            "--help": ["--help"],
            "correspond --help": ["correspond", "--help"],
        }
        if cat.is_file() and dog.is_file():
            cases["correspond (cat -> dog, --no-html)"] = [
                "correspond", str(cat), str(dog), str(low / "markers-cat-dog.yml"),
                "--out", str(out), "--no-html", "-q"]
            cases["transfer (5 poses, --no-html)"] = [
                "transfer", "--poses", *map(str, poses), "--out", str(out), "--no-html", "-q"]
            cases["transfer (5 poses, with their pages)"] = [
                "transfer", "--poses", *map(str, poses), "--out", str(out), "-q"]
        else:
            print(f"(no {low}: the real commands are left out)")
        print("| command | CPU best | CPU median | wall best | modules | imported |")
        print("|---|---|---|---|---|---|")
        for name, cli in cases.items():
            command = [sys.executable, "-c", "pass"] if cli is None else [
                sys.executable, "-m", "deftransfer", *cli]
            # a warm-up run (and the correspondence the transfer reads)
            cpu_seconds(command, args.checkout)
            runs = [cpu_seconds(command, args.checkout) for _ in range(args.runs)]
            cpus = [c for c, _ in runs]
            modules = [] if cli is None else imported(cli, tmp, args.checkout)
            print(f"| {name} | {min(cpus):.3f} s | {statistics.median(cpus):.3f} s | "
                  f"{min(w for _, w in runs):.3f} s | {len(modules) or ''} | "
                  f"{summary(modules) if cli else ''} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Time ``deftransfer markers`` (the marker picker page) on the demo and the reference pairs.

For each pair: the stages in-process (reading, the mirror symmetry of both meshes,
the page), the whole command as a CLI process, best of ``--runs``, and the page's size.

    python scripts/bench_markers.py [--data ../shared/data] [--runs 3]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from deftransfer.commands import run_markers  # noqa: E402


def pairs(data: Path) -> dict[str, tuple[Path, Path, Path]]:
    """The reference marker files (outlier_rates.marker_files' YAML ones)."""
    from outlier_rates import marker_files

    wanted = ("demo", "cat-dog", "cat-lion", "horse-camel")
    return {k: v for k, v in marker_files(data).items() if k in wanted}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()
    print("| pair | load | symmetry | page | whole command | page size |")
    print("|---|---|---|---|---|---|")
    for name, (s, t, m) in pairs(Path(args.data)).items():
        with tempfile.TemporaryDirectory() as tmp:
            best: dict[str, float] = {}
            whole = float("inf")
            for _ in range(args.runs):
                report = run_markers(s, t, m, out_dir=tmp)
                for k, v in report.timings.items():
                    best[k] = min(best.get(k, float("inf")), v)
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-m", "deftransfer", "markers", str(s), str(t),
                                "--markers", str(m), "--out", tmp, "-q"], check=True,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
                whole = min(whole, time.perf_counter() - t0)
            size = (Path(tmp) / "markers.html").stat().st_size / 1e6
        print(f"| {name} | {best['load']:.2f} s | {best['symmetry']:.2f} s | "
              f"{best['html']:.2f} s | {whole:.2f} s | {size:.1f} MB |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

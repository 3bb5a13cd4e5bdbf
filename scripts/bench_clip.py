"""Benchmark long clips: wall time and peak memory of ``deftransfer transfer`` per format.

    python scripts/bench_clip.py [--data ../shared/data] [--frames 200,2000]
                                 [--formats obj,glb,pc2,mdd,npz] [--no-html] [--repeat 1]
    python scripts/bench_clip.py --frames 200,20000 --formats pc2,npz
    python scripts/bench_clip.py --scale --frames 1000 --formats pc2
    python scripts/bench_clip.py --glb-target --formats glb --no-html

A gallop of any length is made by interpolating the paper's ten horse poses in a loop
(linearly, 25 frames between two poses; written a frame at a time as a ``.pc2``). The
horse -> camel correspondence is computed once (``deftransfer correspond``, the paper's
markers); each (frames, format) is then one ``deftransfer transfer --poses clip.pc2``
process: its wall time and its peak resident memory (``ru_maxrss`` of the child), and
the ratio of that peak to the first frame count's. ``--scale`` uses the camel subdivided
twice (701k triangles, as ``scripts/bench.py --scale`` case 3); ``--glb-target`` a
camel read from a glb (the camel written as one by deftransfer), whose glb results keep
its structure. One BLAS thread; the outputs are deleted after each run.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import platform  # noqa: E402
import shutil  # noqa: E402
import struct  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench import write_scale_case  # noqa: E402

from deftransfer.io import glb_bytes, read_config, read_obj, read_obj_pose  # noqa: E402
from deftransfer.mesh import PoseSet  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

#: Frames between two of the horse's poses in the gallop.
BETWEEN = 25


def write_gallop(data: Path, frames: int, path: Path) -> None:
    """A ``.pc2`` of ``frames`` frames interpolated between the horse's poses in a loop,
    written a frame at a time (any length in flat memory)."""
    config = read_config(data / "sumner" / "markers-horse-camel.yml")
    source = read_obj(config.source_reference)
    keys = np.stack([read_obj_pose(p, source) for p in config.source_poses])
    with open(path, "wb") as fh:
        fh.write(struct.pack("<12siiffi", b"POINTCACHE2\0", 1, len(source.V), 1.0, 1.0, frames))
        for k in range(frames):
            a, t = divmod(k / BETWEEN, 1.0)
            i, j = int(a) % len(keys), (int(a) + 1) % len(keys)
            fh.write(((1 - t) * keys[i] + t * keys[j]).astype("<f4").tobytes())


def run(args: list[str]) -> dict:
    """``python -m deftransfer ARGS``: wall seconds, peak RSS (MiB), stdout."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "deftransfer", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    out, err = proc.stdout.read().decode(), proc.stderr.read().decode()
    proc.stdout.close()
    proc.stderr.close()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"deftransfer {' '.join(args)} failed:\n{err}")
    return {"time": wall, "rss": usage.ru_maxrss / 1024, "out": out}


def correspondence(data: Path, folder: Path, scale: bool, glb_target: bool) -> Path:
    """The horse -> camel correspondence (of the subdivided camel with ``scale``, of the
    camel as a glb with ``glb_target``)."""
    if scale:
        paths, _, _ = write_scale_case(data, 3, folder / "case")
        source, target, markers = paths[:3]
    else:
        source = str(data / "sumner" / "horse-poses" / "horse-reference.obj")
        target = str(data / "sumner" / "camel-poses" / "camel-reference.obj")
        markers = str(data / "sumner" / "markers-horse-camel.yml")
    if glb_target:
        camel = read_obj(target)
        target = str(folder / "camel.glb")
        Path(target).write_bytes(glb_bytes(PoseSet(
            mesh=camel, V_poses=camel.V[None], names=("rest",), comments=("",),
            name="camel", fps=None)))
    run(["correspond", source, target, markers, "--out", str(folder / "corr"), "--no-html",
         "-q"])
    return folder / "corr" / "correspondence.npz"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--frames", default="200,2000")
    parser.add_argument("--formats", default="obj,glb,pc2,mdd,npz")
    parser.add_argument("--no-html", action="store_true", help="transfer with --no-html")
    parser.add_argument("--scale", action="store_true", help="the 701k-triangle camel")
    parser.add_argument("--glb-target", action="store_true", help="the camel read from a glb")
    parser.add_argument("--repeat", type=int, default=1, help="runs per cell (best time, "
                        "largest peak; with more than one, the min and median of each)")
    parser.add_argument("--tmp", type=Path, default=None, help="where clips and outputs go")
    args = parser.parse_args()
    frames = [int(f) for f in args.frames.split(",")]
    formats = args.formats.split(",")
    print(f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}, one BLAS thread; "
          f"html {'off' if args.no_html else 'on'}; target "
          f"{'camel subdivided twice (701k triangles)' if args.scale else 'camel'}"
          f"{' read from a glb' if args.glb_target else ''}\n")
    with tempfile.TemporaryDirectory(dir=args.tmp) as tmp:
        folder = Path(tmp)
        corr = correspondence(args.data, folder, args.scale, args.glb_target)
        rows: dict[tuple[int, str], dict] = {}
        for P in frames:
            clip = folder / f"gallop-{P}.pc2"
            write_gallop(args.data, P, clip)
            for fmt in formats:
                runs = []
                for _ in range(args.repeat):
                    out = folder / "out"
                    runs.append(run(["transfer", "--poses", str(clip), "--correspondence",
                                     str(corr), "--out", str(out), "--format", fmt, "-q",
                                     *(["--no-html"] if args.no_html else [])]))
                    shutil.rmtree(out)
                times = [r["time"] for r in runs]
                peaks = [r["rss"] for r in runs]
                best = {"time": min(times), "rss": max(peaks)}
                rows[P, fmt] = best
                base = rows[frames[0], fmt]
                spread = ""
                if args.repeat > 1:  # a shared machine: the spread says how firm they are
                    spread = (f" min/median {min(times):.1f}/{np.median(times):.1f} s, "
                              f"{1e3 * min(times) / P:.1f}/{1e3 * np.median(times) / P:.1f} ms "
                              f"a pose; peak min/median {min(peaks):.0f}/"
                              f"{np.median(peaks):.0f} MiB |")
                print(f"| {P} frames | {fmt} | {best['time']:.1f} s | {best['rss']:.0f} MiB | "
                      f"{best['rss'] / base['rss']:.2f}x |{spread}", flush=True)
            clip.unlink()


if __name__ == "__main__":
    main()

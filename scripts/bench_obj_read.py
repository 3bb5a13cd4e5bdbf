"""Time the OBJ reader on the 701k-triangle camel (the camel subdivided twice, as
``bench.py --scale`` case 3 builds it), best of ``--repeat`` reads.

    python scripts/bench_obj_read.py [--data ../shared/data] [--repeat 7] [--keep DIR]

It writes the case once (with ``write_obj``, as the benchmarks do) into a temporary
folder, or ``--keep DIR`` to reuse it, and prints the best and median read times.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from bench import subdivide  # noqa: E402

from deftransfer.io import mesh_from_arrays, read_config, read_obj, write_obj  # noqa: E402


def camel_701k(data: Path, folder: Path) -> Path:
    """The camel subdivided twice (701k triangles) as an OBJ file in ``folder``."""
    path = folder / "camel-701k.obj"
    if not path.exists():
        config = read_config(data / "sumner" / "markers-horse-camel.yml")
        target = read_obj(config.target_reference)
        V, F = subdivide(target.V, target.F, 2)
        write_obj(path, mesh_from_arrays(V, F), V)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--keep", type=Path, help="folder to write the case into and reuse")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        folder = args.keep or Path(scratch)
        folder.mkdir(parents=True, exist_ok=True)
        path = camel_701k(args.data, folder)
        times = []
        for _ in range(args.repeat):
            start = time.perf_counter()
            mesh = read_obj(path)
            times.append(time.perf_counter() - start)
        print(f"{path.name}: {len(mesh.F)} triangles, {len(mesh.V)} vertices, "
              f"{path.stat().st_size / 2**20:.1f} MiB; read_obj best {min(times):.3f} s, "
              f"median {statistics.median(times):.3f} s of {args.repeat}")


if __name__ == "__main__":
    main()

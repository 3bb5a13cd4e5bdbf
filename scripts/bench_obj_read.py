"""Time the OBJ reader on the 701k-triangle camel (the camel subdivided twice, as
``bench.py --scale`` case 3 builds it), best and median of ``--repeat`` reads.

    python scripts/bench_obj_read.py [--data ../shared/data] [--repeat 7] [--keep DIR]
                                     [--against OTHER_TREE]

It writes the case once (``obj_bytes`` written atomically, as the benchmarks do) into a temporary
folder, or ``--keep DIR`` to reuse it. ``--against`` loads the deftransfer package of
another work tree too (another checkout: the reader before a change) and alternates
the two readers' reads in one process, in CPU time, so a busy machine slows both alike.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from bench import subdivide  # noqa: E402

from deftransfer.io import mesh_from_arrays, obj_bytes, read_config, read_obj  # noqa: E402
from deftransfer.output import write_bytes_atomic  # noqa: E402


def camel_701k(data: Path, folder: Path) -> Path:
    """The camel subdivided twice (701k triangles) as an OBJ file in ``folder``."""
    path = folder / "camel-701k.obj"
    if not path.exists():
        config = read_config(data / "sumner" / "markers-horse-camel.yml")
        target = read_obj(config.target_reference)
        V, F = subdivide(target.V, target.F, 2)
        write_bytes_atomic(path, obj_bytes(mesh_from_arrays(V, F), V))
    return path


def package_io(name: str, tree: Path):
    """The ``io`` package of the deftransfer in work tree ``tree``, imported as ``name``."""
    spec = importlib.util.spec_from_file_location(
        name, tree / "deftransfer" / "__init__.py",
        submodule_search_locations=[str(tree / "deftransfer")])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return importlib.import_module(f"{name}.io")


def compared(path: Path, other: Path, repeat: int) -> str:
    """This tree's read_obj against ``other``'s, alternated, in CPU seconds."""
    readers = {"this": read_obj, "other": package_io("deftransfer_other", other).read_obj}
    times: dict[str, list[float]] = {"this": [], "other": []}
    for i in range(repeat):
        for name in ("this", "other") if i % 2 else ("other", "this"):
            start = time.process_time()
            readers[name](path)
            times[name].append(time.process_time() - start)
    t, o = times["this"], times["other"]
    return (f"CPU s: this tree best {min(t):.3f}, median {statistics.median(t):.3f}; {other} "
            f"best {min(o):.3f}, median {statistics.median(o):.3f}; this / other: medians "
            f"{statistics.median(t) / statistics.median(o):.3f}, bests {min(t) / min(o):.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--keep", type=Path, help="folder to write the case into and reuse")
    parser.add_argument("--against", type=Path, help="another work tree to compare with")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        folder = args.keep or Path(scratch)
        folder.mkdir(parents=True, exist_ok=True)
        path = camel_701k(args.data, folder)
        if args.against:
            print(compared(path, args.against.resolve(), args.repeat))
            return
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

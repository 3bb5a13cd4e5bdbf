"""The Blender add-on as a new user meets it, timed: a Python with nothing but the bpy
module (a stock Blender's), the zip installed and enabled, the demo's YAML markers
loaded, Install SciPy pressed (the package index), then the demo's 16 walk frames
transferred as shape keys (twice: the second reuses the correspondence) and as an
animation, and the results compared with the CLI's.

    python scripts/bench_blender_stock.py [--python STOCK_PYTHON]

``STOCK_PYTHON`` defaults to ``$DEFTRANSFER_STOCK_BPY_PYTHON`` (.ci/run makes one: a venv,
then ``pip install bpy==5.0.1``). The same file runs inside that Python (``--inside``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEMO = ROOT / "deftransfer" / "demo"


def inside(args: argparse.Namespace) -> None:
    """In the stock Blender: every step, timed, into ``args.out`` (JSON) and the
    target's results into ``args.out``.npz."""
    import bpy  # noqa: I001 - first: importing it puts addon_utils on the path
    import numpy as np
    import addon_utils

    times = {}
    start = time.perf_counter()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.preferences.addon_install(filepath=args.zip)
    addon_utils.enable("deftransfer_blender", default_set=True)
    times["zip installed and enabled"] = time.perf_counter() - start
    from deftransfer.io import read_obj  # the zip's copy (vendor/)

    source, target = read_obj(DEMO / "source.obj"), read_obj(DEMO / "target.obj")
    frames = [read_obj(p).V for p in sorted((DEMO / "source-walk").glob("walk_*.obj"))]
    objects = []
    for name, mesh in (("source", source), ("target", target)):
        me = bpy.data.meshes.new(name)
        me.from_pydata(mesh.V.tolist(), [], mesh.F.tolist())
        objects.append(bpy.data.objects.new(name, me))
        bpy.context.scene.collection.objects.link(objects[-1])
    src, tgt = objects
    src.shape_key_add(name="Basis", from_mix=False)
    for k, V in enumerate(frames):
        src.shape_key_add(name=f"walk_{k:02d}", from_mix=False).data.foreach_set(
            "co", np.float32(V).ravel())
    settings = bpy.context.scene.deftransfer
    settings.source, settings.target = src, tgt
    start = time.perf_counter()
    bpy.ops.deftransfer.load_markers(filepath=str(DEMO / "markers.yml"))
    times["YAML markers loaded"] = time.perf_counter() - start
    start = time.perf_counter()
    bpy.ops.deftransfer.install_solver()
    times["Install SciPy"] = time.perf_counter() - start
    addon = sys.modules["deftransfer_blender"]
    line = addon.install.progress.result
    for label in ("shape keys (correspondence included)", "shape keys again (cached)"):
        start = time.perf_counter()
        bpy.ops.deftransfer.transfer_shape_keys()
        times[f"{len(frames)} {label}"] = time.perf_counter() - start
    blocks = tgt.data.shape_keys.key_blocks
    keys = np.empty((len(frames), len(target.V) * 3), np.float32)
    for k in range(len(frames)):
        blocks[k + 1].data.foreach_get("co", keys[k])
    # The walk as an animation: one shape key at full value per frame.
    src_blocks = src.data.shape_keys.key_blocks
    for k in range(len(frames)):
        for j, block in enumerate(src_blocks[1:]):
            block.value = float(j == k)
            block.keyframe_insert("value", frame=k + 1)
    start = time.perf_counter()
    bpy.ops.deftransfer.transfer_animation(frame_start=1, frame_end=len(frames),
                                           folder=str(Path(args.out).parent))
    times[f"{len(frames)} animation frames"] = time.perf_counter() - start
    bpy.ops.deftransfer.uninstall_solver()
    np.save(args.out + ".npy", keys.reshape(len(frames), -1, 3))
    Path(args.out).write_text(json.dumps({"times": times, "install": line}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--python", default=os.environ.get("DEFTRANSFER_STOCK_BPY_PYTHON"))
    parser.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--zip", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.inside:
        inside(args)
        return
    if not args.python:
        parser.error("give --python (a Python with nothing but bpy) or set "
                     "DEFTRANSFER_STOCK_BPY_PYTHON")
    sys.path.insert(0, str(ROOT))
    import numpy as np

    from deftransfer.cli import main as cli
    from deftransfer.geometry import bbox_diagonal
    from deftransfer.io import addon_zip_bytes, read_obj

    with tempfile.TemporaryDirectory(prefix="bench-blender-") as tmp:
        tmp = Path(tmp)
        (tmp / "addon.zip").write_bytes(addon_zip_bytes())
        env = {**os.environ, "BLENDER_USER_RESOURCES": str(tmp / "user"),
               "HOME": str(tmp), "PATH": os.pathsep.join([str(Path(args.python).parent),
                                                         os.defpath])}
        env.pop("PYTHONPATH", None)
        subprocess.run([args.python, __file__, "--inside", "--zip", str(tmp / "addon.zip"),
                        "--out", str(tmp / "out.json")], env=env, check=True)
        got = json.loads((tmp / "out.json").read_text())
        walk = sorted((DEMO / "source-walk").glob("walk_*.obj"))
        start = time.perf_counter()
        cli(["correspond", str(DEMO / "source.obj"), str(DEMO / "target.obj"),
             str(DEMO / "markers.yml"), "--out", str(tmp / "cli"), "--no-html", "--quiet"])
        cli(["transfer", "--poses", *map(str, walk), "--shapes", "--out", str(tmp / "cli"),
             "--no-html", "--quiet"])
        cli_seconds = time.perf_counter() - start
        want = np.stack([read_obj(tmp / "cli" / p.name).V for p in walk])
        keys = np.load(tmp / "out.json.npy").astype(np.float64)
        target = read_obj(DEMO / "target.obj")
        err = np.abs(keys - want).max() / bbox_diagonal(target.V)
    for what, seconds in got["times"].items():
        print(f"{what:45s} {seconds:7.2f} s")
    print(f"{'the CLI: correspond + transfer --shapes':45s} {cli_seconds:7.2f} s")
    print(f"largest difference from the CLI: {err:.1e} of the target's size")
    print(got["install"])


if __name__ == "__main__":
    main()

"""File size and writing time of every result format, for the README's formats table.

    python scripts/format_sizes.py [--data ../shared/data] [--repeat 3]

Transfers the reference data's jobs (horse -> camel, 10 poses; the low-poly cat ->
dog, 36 frames, 13 materials; the demo, 16 frames; the ICT face's 12 blendshapes when
models/ is filled) once, then writes the results in
every registered format and reports the bytes and the best of --repeat writing
times (the machine is shared and noisy: the best run is the reproducible one).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from deftransfer.commands import run_config  # noqa: E402
from deftransfer.io import (  # noqa: E402
    FORMATS,
    PoseSet,
    npz_poses,
    output_format,
    read_config,
    read_obj,
)
from deftransfer.settings import Given  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def jobs(data: Path) -> list[tuple[str, Path, str | None]]:
    found = [
        ("horse → camel", data / "sumner" / "markers-horse-camel.yml", None),
        ("low-poly cat → dog", data / "lowpoly" / "markers-cat-dog.yml", "auto"),
        ("demo", ROOT / "deftransfer" / "demo" / "demo.yaml", None),
        # Needs models/ filled (python scripts/get_data.py --from ../shared/data).
        ("ICT face, 12 blendshapes", ROOT / "configs" / "face-blendshapes.yaml", None),
    ]

    def runnable(config: Path) -> bool:
        if not config.is_file():
            return False
        cfg = read_config(config)
        return all(p.is_file() for p in (cfg.source_reference, cfg.target_reference,
                                         *cfg.source_poses))

    return [j for j in found if runnable(j[1])]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    names = sorted((n for n, f in FORMATS.items() if f.write is not None),
                   key=lambda n: (n != "obj", n))
    print("| job | poses | " + " | ".join(names) + " |")
    print("|---|---:|" + "---:|" * len(names))
    for label, config, scale in jobs(args.data):
        with tempfile.TemporaryDirectory() as tmp:
            _, _, _ = run_config(config, out_dir=tmp,
                                 given=Given(output={"html": False, "formats": ["npz"]},
                                             transfer={"pose_scale": scale}))
            target = read_obj(read_config(config).target_reference)
            pose_names, V = npz_poses(Path(tmp) / f"{target.path.stem}.npz", target)
            poses = PoseSet(mesh=target, V_poses=V, names=tuple(pose_names),
                            name=target.path.stem)
            cells = []
            for name in names:
                best, size = float("inf"), 0
                for _ in range(args.repeat):
                    t0 = time.perf_counter()
                    size = sum(len(data) for _, data in output_format(name).write(poses))
                    best = min(best, time.perf_counter() - t0)
                cells.append(f"{size / 1e6:.2f} MB, {best:.2f} s")
        print(f"| {label} | {len(pose_names)} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""What crash-safe commits cost: staging and committing a run's files, with and
without flushing each to disk (fsync) before the renames.

    python scripts/bench_commit.py [--files 30] [--mib 2] [--repeat 5] [--dir DIR]

The default is about the horse -> camel job with pages (10 OBJs of 3.3 MB, 10 pose
pages of 1 MB, the animation, the reference, the index: some 60 MB). Prints the best
of --repeat runs for each way (shared machines are noisy).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from deftransfer.output.commit import Staging


def commit_time(folder: Path, files: int, size: int) -> float:
    data = b"# deftransfer\n" + os.urandom(size)
    t0 = time.perf_counter()
    with Staging() as stage:
        for i in range(files):
            stage.add(folder / f"r{i:03d}.obj", data)
        stage.add(folder / "index.html", None, last=lambda: b"<!-- deftransfer -->")
        stage.commit()
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--files", type=int, default=30)
    parser.add_argument("--mib", type=float, default=2.0)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--dir", default=None, help="where to write (default: a temp folder)")
    args = parser.parse_args()
    size = int(args.mib * 2**20)
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        folder = Path(tmp)
        with_sync = min(commit_time(folder, args.files, size) for _ in range(args.repeat))
        real = os.fsync
        os.fsync = lambda fd: None
        try:
            without = min(commit_time(folder, args.files, size) for _ in range(args.repeat))
        finally:
            os.fsync = real
    total = args.files * size / 2**20
    print(f"{args.files} files, {total:.0f} MiB: {with_sync:.3f} s with fsync, "
          f"{without:.3f} s without (best of {args.repeat})")


if __name__ == "__main__":
    main()

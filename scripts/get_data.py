"""Fill models/ with the reference data sets the configs in configs/ point to.

    python scripts/get_data.py --from ../shared/data [--copy]

The meshes keep their own third-party licenses and are not part of deftransfer:
``--from DIR`` links (or, with ``--copy``, copies) a local copy into ``models/``.
Without it, this prints where the data is published and which files go where.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MODELS = ROOT / "models"

#: folder in models/ -> what must be in it (relative paths) and where it is published.
SETS = {
    "sumner": {
        "files": [
            "cat-poses/cat-reference.obj", "lion-poses/lion-reference.obj",
            "horse-poses/horse-reference.obj", "camel-poses/camel-reference.obj",
            "markers-cat-lion.yml", "markers-horse-camel.yml",
        ],
        "source": "the data page of Sumner & Popovic 2004, Deformation Transfer for Triangle "
        "Meshes: http://people.csail.mit.edu/sumner/research/deftransfer/data.html "
        "(cat-poses, lion-poses, horse-poses, camel-poses; each folder as published). The marker "
        "files markers-cat-lion.yml and markers-horse-camel.yml come with the project's shared "
        "data folder.",
    },
    "lowpoly": {
        "files": ["cat/cat_reference.obj", "cat/animation/cat_000001.obj",
                  "dog/dog_reference.obj", "markers-cat-dog.yml"],
        "source": "free3d.com (a low-poly rigged cat with a run animation, a low-poly German "
        "shepherd; personal use only), with the marker file markers-cat-dog.yml from the "
        "project's shared data folder.",
    },
    "ict-face": {
        "files": ["generic_neutral_mesh.obj", "identity004.obj", "mouthSmile_R.obj",
                  "vertex_indices.json"],
        "source": "the ICT FaceKit (MIT), github.com/ICT-VGL/ICT-FaceKit, FaceXModel/: the "
        "skin's neutral, expressions and identity components as in the project's shared data "
        "folder (ict-face/). models/face-target/ (the other face with its truth) is then "
        "built from it by scripts/face_case.py.",
    },
}


def install(src: Path, copy: bool) -> list[str]:
    done = []
    for name, spec in SETS.items():
        origin = src / name
        missing = [f for f in spec["files"] if not (origin / f).exists()]
        if missing:
            print(f"skipped models/{name}: {origin / missing[0]} not found", file=sys.stderr)
            continue
        dest = MODELS / name
        MODELS.mkdir(exist_ok=True)  # a fresh clone has only models/README.md, or nothing
        if dest.is_symlink() or dest.is_file():
            dest.unlink()
        elif dest.is_dir():
            shutil.rmtree(dest)
        if copy:
            shutil.copytree(origin, dest)
        else:
            dest.symlink_to(origin.resolve(), target_is_directory=True)
        done.append(f"models/{name} -> {origin.resolve()}" + (" (copied)" if copy else ""))
    return done


def main() -> int:
    parser = argparse.ArgumentParser(description="Fill models/ with the reference data sets.")
    parser.add_argument("--from", dest="src", type=Path, metavar="DIR",
                        help="a local copy of the data (e.g. ../shared/data)")
    parser.add_argument("--copy", action="store_true", help="copy instead of linking")
    args = parser.parse_args()
    if args.src is None:
        print("The reference meshes are not shipped with deftransfer (third-party licenses).")
        for name, spec in SETS.items():
            print(f"\nmodels/{name}/ needs, from {spec['source']}")
            for f in spec["files"]:
                print(f"  models/{name}/{f}")
        print("\nWith a local copy: python scripts/get_data.py --from DIR")
        return 1
    if not args.src.is_dir():
        print(f"get_data: {args.src}: no such folder", file=sys.stderr)
        return 2
    done = install(args.src, args.copy)
    if (MODELS / "ict-face").exists():
        from face_case import write_face_case

        done.append(write_face_case(MODELS / "ict-face", MODELS / "face-target"))
    for line in done:
        print(line)
    return 0 if done else 2


if __name__ == "__main__":
    sys.exit(main())

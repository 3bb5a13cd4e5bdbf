"""Build the bundled ARKit template head (deftransfer/template/) from the ICT FaceKit head.

    python scripts/make_template.py --from ../shared/data/ict-head [--out deftransfer/template]

Writes, from the folder's files only (README "Licenses and data" credits them):

- ``neutral.obj.xz`` + ``ICTFaceModelMaterial.mtl``: the neutral whole head's OBJ file exactly
  as shipped (26,719 vertices, 56 parts, a material each, texture coordinates), xz-compressed
  (2.56 MB -> 452 KB; :func:`deftransfer.io.template.read_template` reads it in 35 ms);
- ``shapes.npz``: every expression as sparse float32 offsets from the neutral (``<name>.index``
  int32 vertex numbers, ``<name>.offset`` (k, 3) float32); offsets under ``DROP`` in every
  coordinate are left out, so each shape is within 1e-5 of the original;
- ``template.json``: the shapes' names in order, which are derived (mirrored) and from what,
  the 68 landmarks (iBUG 68-point order) with names, the mirror map's measured residual
  and the credit;
- ``LICENSE``: the ICT FaceKit's MIT licence.

Shapes the folder gives on one side only (``browInnerUp_L``, ``eyeLookDown_R``, ``eyeSquint_L``,
``jawLeft``, ``mouthSmile_R``) get their other side by mirroring through the head's own
symmetry (x -> -x, each vertex to the nearest vertex of the mirrored head). They are marked
derived in ``template.json`` and in the docs: the mirror map itself is exact on 99.6 % of the
vertices, but the model's own left and right shapes are not exact mirrors of each other
(its eyeBlink_L mirrored differs from its eyeBlink_R by 3.8 % of the shape, measured here
and written to template.json), so a derived shape is a plausible half, not the model's.
"""

from __future__ import annotations

import argparse
import json
import lzma
import shutil
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from deftransfer.io.obj import read_obj, read_obj_pose  # noqa: E402

#: An offset whose three coordinates are all under this is stored as zero.
DROP = 5e-6

#: The folder's expressions (the model's names), then those derived by mirroring: derived <- given.
GIVEN = ("browInnerUp_L", "eyeBlink_L", "eyeBlink_R", "eyeLookDown_R", "eyeSquint_L",
         "jawForward", "jawLeft", "jawOpen", "mouthClose", "mouthPucker", "mouthRollUpper",
         "mouthSmile_R")
MIRRORED = {"browInnerUp_R": "browInnerUp_L", "eyeLookDown_L": "eyeLookDown_R",
            "eyeSquint_R": "eyeSquint_L", "jawRight": "jawLeft", "mouthSmile_L": "mouthSmile_R"}


def landmark_names() -> list[str]:
    """The iBUG 68 points' names, sides the character's own (point 1 is on its right)."""
    jaw = [f"jaw line {i} of 17 ({'right' if i < 9 else 'left' if i > 9 else 'chin'})"
           for i in range(1, 18)]
    brows = ([f"right brow {w}" for w in ("outer end", "outer middle", "middle", "inner middle",
                                          "inner end")]
             + [f"left brow {w}" for w in ("inner end", "inner middle", "middle", "outer middle",
                                           "outer end")])
    nose = ["nose bridge top", "nose bridge upper middle", "nose bridge lower middle", "nose tip",
            "right nostril outer", "right nostril inner", "under the nose tip",
            "left nostril inner", "left nostril outer"]
    eyes = ["right eye outer corner", "right upper lid outer", "right upper lid inner",
            "right eye inner corner", "right lower lid inner", "right lower lid outer",
            "left eye inner corner", "left upper lid inner", "left upper lid outer",
            "left eye outer corner", "left lower lid outer", "left lower lid inner"]
    outer = ["right mouth corner", "upper lip right outer", "upper lip right peak",
             "upper lip middle", "upper lip left peak", "upper lip left outer",
             "left mouth corner", "lower lip left outer", "lower lip left middle",
             "lower lip middle", "lower lip right middle", "lower lip right outer"]
    inner = ["right inner mouth corner", "upper inner lip right", "upper inner lip middle",
             "upper inner lip left", "left inner mouth corner", "lower inner lip left",
             "lower inner lip middle", "lower inner lip right"]
    names = jaw + brows + nose + eyes + outer + inner
    assert len(names) == 68 and len(set(names)) == 68
    return names


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--from", dest="src", type=Path, required=True, help="the ict-head folder")
    ap.add_argument("--out", type=Path,
                    default=Path(__file__).resolve().parents[1] / "deftransfer" / "template")
    args = ap.parse_args(argv)
    src, out = args.src, args.out
    out.mkdir(parents=True, exist_ok=True)
    neutral = read_obj(src / "generic_neutral_mesh.obj")
    V = neutral.V
    indices = json.loads((src / "vertex_indices.json").read_text())

    # The mirror map: x -> -x, nearest vertex; its residual is what a derived shape inherits.
    dist, mirror = cKDTree(V).query(V * [-1.0, 1.0, 1.0])
    diagonal = float(np.linalg.norm(V.max(0) - V.min(0)))

    offsets = {name: read_obj_pose(src / f"{name}.obj", neutral) - V for name in GIVEN}
    for name, of in MIRRORED.items():
        offsets[name] = (offsets[of] * [-1.0, 1.0, 1.0])[mirror]
    blink_mirrored = (offsets["eyeBlink_L"] * [-1.0, 1.0, 1.0])[mirror]
    blink_gap = float(np.linalg.norm(blink_mirrored - offsets["eyeBlink_R"])
                      / np.linalg.norm(offsets["eyeBlink_R"]))

    arrays, order = {}, sorted(offsets)
    for name in order:
        D = offsets[name]
        keep = np.flatnonzero(np.abs(D).max(axis=1) >= DROP)
        arrays[f"{name}.index"] = keep.astype(np.int32)
        arrays[f"{name}.offset"] = D[keep].astype(np.float32)
    np.savez_compressed(out / "shapes.npz", **arrays)

    (out / "neutral.obj.xz").write_bytes(lzma.compress(
        (src / "generic_neutral_mesh.obj").read_bytes(), preset=9 | lzma.PRESET_EXTREME))
    shutil.copyfile(src / "ICTFaceModelMaterial.mtl", out / "ICTFaceModelMaterial.mtl")
    shutil.copyfile(src / "LICENSE", out / "LICENSE")
    meta = {
        "name": "ICT FaceKit generic neutral head",
        "credit": "ICT FaceKit, USC Institute for Creative Technologies (MIT licence, LICENSE "
                  "here): github.com/ICT-VGL/ICT-FaceKit, FaceXModel/",
        "left": "the character's own left (+x); _L/_R as the ICT FaceKit names them",
        "shapes": order,
        "derived": {name: f"mirrored from {of}" for name, of in MIRRORED.items()},
        "model_expressions": indices["expressions"],
        "landmarks": [int(i) for i in indices["idx_to_landmark_verts"]],
        "landmark_names": landmark_names(),
        "mirror": {
            "exact_vertices": int((dist == 0).sum()), "vertices": len(V),
            "residual_max": float(dist.max()),
            "residual_max_percent_of_diagonal": 100 * float(dist.max()) / diagonal,
            "model_blink_mirror_gap_relative": blink_gap,
        },
        "dropped_offsets_under": DROP,
    }
    (out / "template.json").write_text(json.dumps(meta, indent=1) + "\n")
    size = sum(p.stat().st_size for p in out.iterdir())
    print(f"{out}: {len(order)} shapes ({len(MIRRORED)} derived), {size / 1e6:.2f} MB; mirror map "
          f"exact on {(dist == 0).sum()}/{len(V)} vertices, residual max {dist.max():.4g} "
          f"({100 * dist.max() / diagonal:.3f} % of the diagonal); the model's blink mirrored "
          f"differs from its other blink by {100 * blink_gap:.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())

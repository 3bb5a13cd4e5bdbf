"""The Khronos glTF-Validator on the glb of real transfers: 0 errors and 0 warnings.

Needs Node.js and the npm package ``gltf-validator`` (``npm install -g gltf-validator``,
as .ci/run does); skipped with the reason when either is missing.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import DATA, ROOT, needs_data

from deftransfer.pipeline import run_config

SCRIPT = ROOT / "scripts" / "validate_gltf.js"


@functools.cache
def _node_path() -> str | None:
    """The global node_modules folder if it holds gltf-validator, else None."""
    if not shutil.which("node") or not shutil.which("npm"):
        return None
    root = subprocess.run(["npm", "root", "-g"], capture_output=True, text=True).stdout.strip()
    return root if root and (Path(root) / "gltf-validator").is_dir() else None


needs_validator = pytest.mark.skipif(
    _node_path() is None,
    reason="the Khronos glTF-Validator is not installed (needs node and "
    "'npm install -g gltf-validator')",
)


def validate(path: Path) -> dict:
    env = {**os.environ, "NODE_PATH": _node_path() or ""}
    done = subprocess.run(["node", str(SCRIPT), str(path)], capture_output=True, text=True,
                          env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)["issues"]


def assert_clean(path: Path) -> None:
    issues = validate(path)
    bad = [m for m in issues["messages"] if m["severity"] <= 1]  # 0 errors, 1 warnings
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, bad


@needs_validator
def test_demo_glb_is_valid(tmp_path):
    run_config(ROOT / "configs" / "demo.yaml", out_dir=tmp_path, html=False, formats=["glb"])
    assert_clean(tmp_path / "target.glb")


@needs_validator
@pytest.mark.data
@needs_data("lowpoly/markers-cat-dog.yml", "lowpoly/dog/dog_reference.mtl")
def test_lowpoly_dog_glb_with_materials_is_valid(tmp_path):
    run_config(DATA / "lowpoly" / "markers-cat-dog.yml", out_dir=tmp_path, html=False,
               pose_scale="auto", formats=["glb"])
    glb = tmp_path / "dog_reference.glb"
    doc_size = glb.stat().st_size
    assert_clean(glb)
    assert doc_size < 0.6e6  # 36 morph targets of 13 materials' primitives


@needs_validator
@pytest.mark.data
@needs_data("ict-face/generic_neutral_mesh.obj", "ict-face/jawForward.obj")
def test_ict_expressions_as_blendshapes_are_valid(tmp_path):
    """The writer on the face case itself: ICT's 12 expressions as shapes of its neutral."""
    from deftransfer.io import PoseSet, glb_bytes, read_obj, read_obj_pose

    face = DATA / "ict-face"
    neutral = read_obj(face / "generic_neutral_mesh.obj")
    paths = sorted(p for p in face.glob("*.obj") if p.stem[0].islower() and p.stem not in
                   ("generic_neutral_mesh",) and not p.stem.startswith("identity"))
    V = np.stack([read_obj_pose(p, neutral) for p in paths])
    glb = tmp_path / "face.glb"
    glb.write_bytes(glb_bytes(PoseSet(mesh=neutral, V_poses=V, names=tuple(p.stem for p in paths),
                                      fps=None)))
    assert len(paths) == 12
    assert_clean(glb)


FACE_CONFIG = ROOT / "configs" / "face-blendshapes.yaml"


@needs_validator
@pytest.mark.data
@pytest.mark.skipif(not FACE_CONFIG.is_file(), reason=f"{FACE_CONFIG} not written yet (issue #8)")
@needs_data("ict-face/generic_neutral_mesh.obj")
def test_face_blendshapes_glb_is_valid(tmp_path):
    run_config(FACE_CONFIG, out_dir=tmp_path, html=False, formats=["glb"], shapes=True)
    (glb,) = tmp_path.glob("*.glb")
    assert_clean(glb)

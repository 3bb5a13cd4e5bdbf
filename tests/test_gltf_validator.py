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
from helpers import DATA, ROOT, needs_data

from deftransfer.commands import run_config
from deftransfer.settings import Given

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
    run_config(ROOT / "deftransfer" / "demo" / "demo.yaml", out_dir=tmp_path,
               given=Given(output={"html": False, "formats": ["glb"]}))
    assert_clean(tmp_path / "target.glb")


@needs_validator
@pytest.mark.data
@needs_data("lowpoly/markers-cat-dog.yml", "lowpoly/dog/dog_reference.mtl")
def test_lowpoly_dog_glb_with_materials_is_valid(tmp_path):
    run_config(DATA / "lowpoly" / "markers-cat-dog.yml", out_dir=tmp_path,
               given=Given(output={"html": False, "formats": ["glb"]},
                           transfer={"pose_scale": "auto"}))
    glb = tmp_path / "dog_reference.glb"
    doc_size = glb.stat().st_size
    assert_clean(glb)
    assert doc_size < 0.6e6  # 36 morph targets of 13 materials' primitives


FACE_CONFIG = ROOT / "configs" / "face-blendshapes.yaml"


def _config_inputs_missing(config: Path) -> str | None:
    """Why ``config`` cannot run here (its models/ not filled), or None."""
    if not config.is_file():
        return f"{config} not found"
    from deftransfer.errors import DeftransferError
    from deftransfer.io import read_config

    try:
        cfg = read_config(config)
    except DeftransferError as err:
        return str(err)
    missing = [p for p in (cfg.source_reference, cfg.target_reference, *cfg.source_poses)
               if not p.is_file()]
    return (f"{missing[0]} not found (fill models/: python scripts/get_data.py --from "
            "../shared/data)") if missing else None


@needs_validator
@pytest.mark.data
@pytest.mark.skipif(_config_inputs_missing(FACE_CONFIG) is not None,
                    reason=f"{_config_inputs_missing(FACE_CONFIG)}")
# A lid contact on the re-meshed face closes part way (closing it fully would fold a
# triangle: tests/test_contacts.py pins that warning); this test is about the glb.
@pytest.mark.filterwarnings("ignore:pose .*a contact closes only:UserWarning")
def test_face_config_writes_a_valid_blendshape_glb(tmp_path):
    """The ICT FaceKit's 12 expressions transferred still to another face
    (scripts/face_case.py), one morph target each."""
    run_config(FACE_CONFIG, out_dir=tmp_path,
               given=Given(output={"html": True, "formats": ["glb"], "shapes": True}))
    (glb,) = tmp_path.glob("*.glb")
    assert_clean(glb)
    data = glb.read_bytes()
    doc = json.loads(data[20 : 20 + int.from_bytes(data[12:16], "little")])
    assert {len(p["targets"]) for m in doc["meshes"] for p in m["primitives"]} == {12}
    assert "dt-shape" in (tmp_path / "index.html").read_text()  # the slider grid


@needs_validator
def test_a_result_in_a_glb_targets_structure_is_valid(tmp_path):
    """The target's own glb (a moved, turned, scaled node, its own morph targets and their
    animation) with the poses as its morph targets, sparse deltas and a new animation."""
    import struct

    from deftransfer.io import PoseSet, glb_bytes, read_glb, read_obj
    from deftransfer.io.gltf import glb_files

    obj = read_obj(ROOT / "deftransfer" / "demo" / "target.obj")
    data = glb_bytes(PoseSet(mesh=obj, V_poses=np.stack([obj.V * 1.1, obj.V * 0.9]),
                             names=("own", "other"), fps=24))
    size = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20 : 20 + size])
    doc["nodes"] = [{"children": [1], "translation": [0, 1, 0], "scale": [2, 2, 2]},
                    {"mesh": 0, "rotation": [0.5, 0.5, 0.5, 0.5]}]
    doc["scenes"] = [{"nodes": [0]}]
    doc["animations"][0]["channels"][0]["target"]["node"] = 1
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    rest = data[20 + size :]
    (tmp_path / "t.glb").write_bytes(b"glTF" + struct.pack(
        "<III", 2, 20 + len(text) + len(rest), len(text)) + data[16:20] + text + rest)
    target = read_glb(tmp_path / "t.glb")
    V = np.stack([target.V, target.V + [0, 0.1, 0]])
    V[1, : len(V[1]) // 2] = target.V[: len(V[1]) // 2]  # half at rest: sparse deltas
    ((name, out),) = glb_files(PoseSet(mesh=target, V_poses=V, names=("rest", "up"), fps=12))
    (tmp_path / name).write_bytes(out)
    assert_clean(tmp_path / name)


@needs_validator
def test_a_glb_of_a_mesh_of_parts_is_valid(tmp_path, sphere):
    from helpers import parts_mesh

    from deftransfer.io import PoseSet, glb_bytes

    mesh = parts_mesh(sphere)
    (tmp_path / "parts.glb").write_bytes(glb_bytes(PoseSet(
        mesh=mesh, V_poses=np.stack([mesh.V * 2, mesh.V + 1]), names=("big", "up"), fps=12)))
    assert_clean(tmp_path / "parts.glb")

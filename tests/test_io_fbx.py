"""FBX in (deftransfer.io.fbx): files made by Blender's own FBX exporter (the bpy wheel, one
run for the module) read back against Blender's OBJ export of the same objects."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, run_cli

from deftransfer.errors import MeshError
from deftransfer.geometry import bbox_diagonal
from deftransfer.io import fbx, fbx_poses, read_fbx, read_obj

pytest.importorskip("ufbx", reason="ufbx is not installed: pip install 'deftransfer[fbx]'")

#: The head's scene unit scale (1 Blender unit = 1 cm): FBX is read in metres.
UNIT = 0.01


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> Path:
    from test_blender_addon import bpy_python

    python = bpy_python()
    if python is None:
        pytest.skip("no Python with the bpy module: set DEFTRANSFER_BPY_PYTHON")
    d = tmp_path_factory.mktemp("fbx")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    done = subprocess.run([python, str(ROOT / "tests" / "blender" / "export_fbx.py"), str(d)],
                          capture_output=True, text=True, env=env, check=False, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return d


def close(got, want) -> float:
    return float(np.abs(np.asarray(got) - want).max() / bbox_diagonal(want))


def test_a_head_with_shape_keys_a_transform_and_a_unit_scale(made):
    mesh = read_fbx(made / "head.fbx")
    truth = read_obj(made / "head.obj")
    assert close(mesh.V, truth.V * UNIT) < 1e-6 and np.array_equal(mesh.F, truth.F)
    assert mesh.parts is None
    names, V = fbx_poses(made / "head.fbx", mesh)
    assert names == ["smile", "jaw open"]
    want = np.stack([read_obj(made / f"head-{n}.obj").V * UNIT for n in names])
    assert close(V, want) < 1e-6


def test_several_objects_are_parts_named_after_them(made):
    mesh, truth = read_fbx(made / "two.fbx"), read_obj(made / "two.obj")
    assert sorted(mesh.parts.names) == ["Ball", "Box"] and mesh.parts.kind == "object"
    for name in mesh.parts.names:
        ours = np.unique(mesh.F[mesh.parts.triangles(name)])
        theirs = np.unique(truth.F[truth.parts.triangles(name)])
        assert close(mesh.V[ours], truth.V[theirs]) < 1e-6
    names, V = fbx_poses(made / "two.fbx", mesh)
    box = np.unique(mesh.F[mesh.parts.triangles("Box")])
    assert names == ["up"] and sorted(np.ptp(np.asarray(V)[0][box], axis=0)) == pytest.approx(
        [2, 2, 3])


def test_an_fbx_head_is_the_source_and_the_target(made, tmp_path, capsys):
    """Without poses, the FBX source's shape keys are the poses (as shapes); onto itself
    they come back."""
    head = made / "head.fbx"
    mesh = read_fbx(head)
    markers = tmp_path / "markers.yml"
    markers.write_text("markers:\n" + "".join(f"  - [{i}, {i}]\n" for i in range(0, 40, 4)))
    out = tmp_path / "out"
    assert run_cli(["correspond", head, head, markers, "--out", out, "--no-html"],
                   capsys)[0] == 0
    code, _, err = run_cli(["transfer", "--out", out, "--no-html"], capsys)
    assert code == 0, err
    assert "the source's morph targets (shape keys) are the poses" in err
    _, want = fbx_poses(head, mesh)
    got = np.stack([read_obj(out / f"{n}.obj").V for n in ("smile", "jaw open")])
    assert close(got, np.asarray(want)) < 1e-5


@pytest.mark.parametrize("content, why", [
    (b"", "the file is empty"),
    (b"Kaydara FBX Binary  \x00\x1a\x00" + b"\xff" * 64, "not a readable FBX file"),
    ("truncated", "not a readable FBX file"),
    ("empty scene", "has no geometry"),
])
def test_bad_fbx_files_get_one_line_and_leave_nothing(made, tmp_path, capsys, content, why):
    path = tmp_path / "bad.fbx"
    if content == "truncated":
        data = (made / "head.fbx").read_bytes()
        path.write_bytes(data[: len(data) // 3])
    elif content == "empty scene":
        path = made / "empty.fbx"
    else:
        path.write_bytes(content)
    with pytest.raises(MeshError, match=f"^{path}: {why}"):
        read_fbx(path)
    code, _, err = run_cli(["correspond", path, made / "head.fbx", tmp_path / "m.yml",
                            "--out", tmp_path / "out", "--no-html"], capsys)
    assert code != 0 and err.count("\n") == 1 and why in err, err
    assert not (tmp_path / "out").exists()


def test_a_crash_of_the_native_reader_is_one_line(made, tmp_path, monkeypatch):
    crash = tmp_path / "crash.py"
    crash.write_text("import ctypes\nctypes.string_at(0)\n")
    monkeypatch.setattr(fbx, "READER_SCRIPT", crash)
    monkeypatch.setattr(fbx, "READ_CACHE", {})
    with pytest.raises(MeshError, match=r"head.fbx: the FBX reader \(ufbx\) crashed on it "
                       r"\((signal 11|exit status \d+)\); export it again, or as glb or USD"):
        read_fbx(made / "head.fbx")

"""The Blender add-on (deftransfer.blender) in a real Blender: the ``bpy`` 5.0.1 module.

The Blender part runs in a subprocess (tests/blender/addon_scenario.py) of a Python that
has ``bpy``: ``DEFTRANSFER_BPY_PYTHON`` (.ci/run makes a venv for it: bpy pins NumPy < 2),
else this Python when it has ``bpy``; skipped otherwise. What Blender holds afterwards
is compared with the CLI's results for the same meshes, written as OBJ files.
"""

from __future__ import annotations

import ast
import importlib.util
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, bend, icosphere, run_cli, write_obj_text

from deftransfer.geometry import bbox_diagonal
from deftransfer.io import (
    ADDON_NAME,
    ZIP_NAME,
    addon_zip_bytes,
    markers_yaml,
    pc2_poses,
    read_markers,
    read_obj,
)
from deftransfer.mesh import mesh_from_arrays

SCRIPT = ROOT / "tests" / "blender" / "addon_scenario.py"


def bpy_python() -> str | None:
    """A Python that has the bpy module, or None."""
    given = os.environ.get("DEFTRANSFER_BPY_PYTHON")
    if given:
        return given
    return sys.executable if importlib.util.find_spec("bpy") else None


needs_bpy = pytest.mark.skipif(
    bpy_python() is None,
    reason="no Python with the bpy module: pip install \"deftransfer[blender]\" (Python 3.11) "
    "or set DEFTRANSFER_BPY_PYTHON to a Python that has it")


def cli(*args: str) -> None:
    """``deftransfer ARGS --quiet``, in this process (module fixtures have no capsys)."""
    from deftransfer.cli import main

    assert main([*args, "--quiet"]) == 0


@pytest.fixture(scope="module")
def scene_data(tmp_path_factory) -> tuple[Path, dict]:
    """An ellipsoid source (triangles and quads) with 3 shape keys, another ellipsoid
    target, 12 markers; as arrays for
    Blender and as OBJ files (and a marker file) for the CLI."""
    d = tmp_path_factory.mktemp("addon")
    Vs, Fs = icosphere(2)
    Vt, Ft = icosphere(3)
    Vs, Vt = Vs * [1.1, 1.0, 0.9], Vt * [1.3, 0.9, 0.7]
    # A quarter of the source's triangles merged with their middle neighbours into quads
    # (the last subdivision's corner triangle [a, ab, ca] and middle one [ab, bc, ca]):
    # Blender and the OBJ reader must triangulate them alike.
    quads = np.column_stack([Fs[:80, :2], Fs[240:, 1], Fs[:80, 2]])
    Fs = [*quads.tolist(), *Fs[80:240].tolist()]
    shapes = np.stack([bend(Vs, 0.3), bend(Vs, -0.6), Vs * [1.0, 1.2, 1.0]])
    # Blender stores float32: the CLI gets the same numbers.
    Vs, Vt, shapes = (np.float32(X).astype(np.float64) for X in (Vs, Vt, shapes))
    names = np.array(["bend", "bend back", "stretch"])
    write_obj_text(d / "source.obj", Vs, Fs)
    write_obj_text(d / "target.obj", Vt, Ft)
    for name, V in zip(names, shapes, strict=True):
        write_obj_text(d / f"{name}.obj", V, Fs)
    M = np.stack([np.arange(12), np.arange(12)], axis=1)
    (d / "markers.yml").write_text(markers_yaml(M))
    data = dict(Vs=Vs, Fs=np.concatenate(Fs), Fs_sizes=[len(f) for f in Fs], Vt=Vt, Ft=Ft,
                shapes=shapes, shape_names=names, markers=str(d / "markers.yml"))
    return d, data


def run_blender(folder: Path, data: dict, mode: str, **extra) -> dict:
    folder.mkdir(exist_ok=True)
    np.savez(folder / "in.npz", folder=str(folder), mode=mode, **data, **extra)
    env = {**os.environ, "BLENDER_USER_RESOURCES": str(folder / "blender-user")}
    env.pop("PYTHONPATH", None)
    if mode == "repo":  # the zip's add-on brings its own deftransfer
        env["PYTHONPATH"] = str(ROOT)
    done = subprocess.run([bpy_python(), str(SCRIPT), str(folder / "in.npz"),
                           str(folder / "out.npz")], capture_output=True, text=True, env=env,
                          check=False, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return {**np.load(folder / "out.npz"), "folder": folder, "stdout": done.stdout}


@pytest.fixture(scope="module")
def cli_shapes(scene_data) -> tuple[Path, np.ndarray]:
    """``deftransfer correspond`` and ``transfer --shapes`` on the OBJ files."""
    d, data = scene_data
    cli("correspond", str(d / "source.obj"), str(d / "target.obj"), str(d / "markers.yml"),
        "--out", str(d / "cli"), "--no-html")
    cli("transfer", "--poses", *(str(d / f"{n}.obj") for n in data["shape_names"]),
        "--shapes", "--out", str(d / "cli"), "--no-html")
    return d / "cli", np.stack([read_obj(d / "cli" / f"{n}.obj").V
                                for n in data["shape_names"]])


@pytest.fixture(scope="module")
def in_blender(scene_data, tmp_path_factory) -> dict:
    d, data = scene_data
    return run_blender(tmp_path_factory.mktemp("repo"), data, "repo")


def assert_close_to_size(got: np.ndarray, want: np.ndarray, V_target: np.ndarray) -> None:
    """Equal to 1e-5 of the target's size (Blender stores float32)."""
    err = np.abs(np.asarray(got, np.float64) - want).max() / bbox_diagonal(V_target)
    assert err < 1e-5, err


@needs_bpy
def test_transfer_shape_keys_equals_the_cli(scene_data, cli_shapes, in_blender):
    d, data = scene_data
    _, want = cli_shapes
    assert in_blender["key_names"].tolist() == ["Basis", *data["shape_names"]]
    np.testing.assert_array_equal(in_blender["key_co"][0], np.float32(data["Vt"]))
    assert_close_to_size(in_blender["key_co"][1:], want, data["Vt"])
    # Transferred twice with the same meshes and markers, then after a marker changed:
    # the correspondence is made again only then.
    assert in_blender["correspondences"] == 2
    # The summary and the marker checks' warnings (for the changed marker) are reported.
    lines = in_blender["stdout"].splitlines()
    assert lines.count("Info: 3 shape keys transferred from source onto target (the "
                       "deftransfer library)") == 3
    assert "Info: correspondence: the target's, unchanged meshes and markers" in lines
    assert [line for line in lines if line.startswith(
        "Warning: the panel's markers: target vertex 1 is the partner of 2 source vertices")]


@needs_bpy
def test_transfer_animation_plays_the_cli_frames(scene_data, cli_shapes, in_blender,
                                                 tmp_path):
    d, data = scene_data
    frames = in_blender["source_frames"].astype(np.float64)
    # The source really moves (shape key values, a twist modifier and an armature, keyed).
    assert np.abs(frames[-1] - frames[0]).max() > 0.1 and in_blender["rig_moves"] > 0.1
    faces = np.split(data["Fs"], np.cumsum(data["Fs_sizes"])[:-1])
    paths = [write_obj_text(tmp_path / f"f{k}.obj", V, faces) for k, V in enumerate(frames)]
    cli("transfer", "--poses", *map(str, paths), "--correspondence",
        str(cli_shapes[0] / "correspondence.npz"), "--out", str(tmp_path / "out"),
        "--no-html")
    want = np.stack([read_obj(tmp_path / "out" / f"f{k}.obj").V for k in range(len(paths))])
    assert_close_to_size(in_blender["target_frames"], want, data["Vt"])
    # The PC2 is beside the .blend file and holds exactly those frames.
    pc2 = Path(str(in_blender["pc2"]))
    assert pc2 == in_blender["folder"] / "target.pc2"
    _, cached = pc2_poses(pc2, mesh_from_arrays(data["Vt"], data["Ft"]))
    assert_close_to_size(cached, want, data["Vt"])
    assert in_blender["modifier_first"]


@needs_bpy
def test_marker_operators(scene_data, in_blender):
    d, data = scene_data
    loaded = np.stack([np.arange(12), np.arange(12)], axis=1)
    np.testing.assert_array_equal(in_blender["loaded"], loaded)
    # add_pair by indices, then by the vertices selected in multi-object edit mode.
    assert in_blender["added"].tolist() == [[100, 300], [101, 301]]
    np.testing.assert_array_equal(in_blender["after_remove"], loaded)
    assert in_blender["selected"].tolist() == [[2], [2]]  # the row's two vertices
    assert in_blender["selected_in_edit_mode"].tolist() == [[3], [3]]
    errors = in_blender["errors"].tolist()
    assert "source vertex 0 is given 2 different targets [0, 5]; keep one" in errors[0]
    assert "source: has no vertex 100000 (it has 162, 0-based)" in errors[1]
    assert "source: not in edit mode; select the source and the target, Tab" in errors[2]
    assert "frames 5 to 2: the end is before the start" in errors[3]
    assert "target: has no shape keys but the basis; add the shapes" in errors[4]
    np.testing.assert_array_equal(read_markers(in_blender["folder"] / "saved.yml"), loaded)
    # mirror_pairs adds the mirror images of pairs 0, 4 and 8: both ellipsoids' planes
    # are alike, so the image of a pair (i, i) is a pair (j, j) (the target's first
    # vertices are the source's), with j the reflection of i.
    mirrored = in_blender["mirrored"]
    np.testing.assert_array_equal(mirrored[:3], loaded[[0, 4, 8]])
    added = mirrored[3:]
    assert len(added) and (added[:, 0] == added[:, 1]).all()
    Vs = data["Vs"]
    reflections = np.diag([-2.0, -2.0, -2.0]) + 1  # in the planes x = 0, y = 0, z = 0
    for s, _ in added:
        assert min(np.abs(Vs[s] * r - Vs[[0, 4, 8]]).max(axis=1).min()
                   for r in reflections) < 1e-6


@needs_bpy
def test_the_zip_installs_and_runs_the_executable(scene_data, cli_shapes, tmp_path):
    d, data = scene_data
    cli("blender", "--out", str(tmp_path))
    exe = Path(bpy_python()).parent / "deftransfer"
    if not exe.is_file():
        pytest.skip(f"no deftransfer executable beside {bpy_python()}")
    got = run_blender(tmp_path / "zip", data, "zip", zip=str(tmp_path / ZIP_NAME), exe=str(exe))
    addon = Path(str(got["module"])).parent
    assert addon.name == ADDON_NAME
    assert Path(str(got["library"])) == addon / "vendor" / "deftransfer" / "__init__.py"
    assert_close_to_size(got["key_co"][1:], cli_shapes[1], data["Vt"])


def test_the_zip_is_an_add_on_blender_can_read(tmp_path):
    data = addon_zip_bytes()
    assert data == addon_zip_bytes()  # deterministic
    path = tmp_path / ZIP_NAME
    path.write_bytes(data)
    with zipfile.ZipFile(path) as archive:
        names = archive.namelist()
        init = archive.read(f"{ADDON_NAME}/__init__.py")
    assert {f"{ADDON_NAME}/{m}.py" for m in ("__init__", "operators", "props", "ui")} <= set(
        names)
    assert f"{ADDON_NAME}/vendor/deftransfer/io/markers.py" in names
    assert not [n for n in names if "/vendor/deftransfer/blender/" in n or "__pycache__" in n]
    # Blender reads bl_info from the syntax tree, without importing the module.
    (info,) = [node.value for node in ast.parse(init).body if isinstance(node, ast.Assign)
               and node.targets[0].id == "bl_info"]
    info = ast.literal_eval(info)
    assert info["blender"] == (4, 2, 0) and info["name"] == "deftransfer"


def test_the_blender_command_replaces_only_its_own_zip(tmp_path, capsys):
    code, out, _ = run_cli(["blender", "--out", str(tmp_path)], capsys)
    assert code == 0 and f"{tmp_path / ZIP_NAME}; install it in Blender" in out
    assert run_cli(["blender", "--out", str(tmp_path)], capsys)[0] == 0  # its own: replaced
    (tmp_path / ZIP_NAME).write_bytes(b"the user's own file")
    code, _, err = run_cli(["blender", "--out", str(tmp_path)], capsys)
    assert code == 2 and err.count("\n") == 1
    assert "deftransfer_blender.zip: exists and is not a result of deftransfer" in err
    assert (tmp_path / ZIP_NAME).read_bytes() == b"the user's own file"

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
import re
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from helpers import (
    ROOT,
    bend,
    icosphere,
    run_cli,
    write_obj_text,
)

from deftransfer import __version__
from deftransfer.arkit import ARKIT_NAMES
from deftransfer.blender import engine, install, option_properties
from deftransfer.blender.packaging import ADDON_NAME, ZIP_NAME, addon_zip_bytes
from deftransfer.errors import DeftransferError
from deftransfer.geometry import bbox_diagonal
from deftransfer.io import (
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
def scene_data(tmp_path_factory, arkit_head) -> tuple[Path, dict]:
    """An ellipsoid source (triangles and quads) with 3 shape keys, another ellipsoid
    target, 12 markers, and the ``arkit_head`` fixture's head (and its correspondence) for
    the ARKit button; as
    arrays for Blender and as OBJ files (and a marker file) for the CLI."""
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
    # A head for the ARKit button (float32, as Blender holds it) and its template markers.
    head = read_obj(arkit_head / "head.obj")
    data = dict(Vs=Vs, Fs=np.concatenate(Fs), Fs_sizes=[len(f) for f in Fs], Vt=Vt, Ft=Ft,
                shapes=shapes, shape_names=names, markers=str(d / "markers.yml"),
                head_V=head.V, head_F=head.F, head_markers=str(arkit_head / "markers.yml"),
                head_correspondence=str(arkit_head / "out" / "correspondence.npz"))
    return d, data


def run_blender(folder: Path, data: dict, mode: str, *, python: str | None = None,
                env: dict | None = None, **extra) -> dict:
    folder.mkdir(exist_ok=True)
    np.savez(folder / "in.npz", folder=str(folder), mode=mode, **data, **extra)
    env = {**os.environ, **(env or {}), "BLENDER_USER_RESOURCES": str(folder / "blender-user")}
    env.pop("PYTHONPATH", None)
    if mode == "repo":  # the zip's add-on brings its own deftransfer
        env["PYTHONPATH"] = str(ROOT)
    done = subprocess.run([python or bpy_python(), str(SCRIPT), str(folder / "in.npz"),
                           str(folder / "out.npz")], capture_output=True, text=True, env=env,
                          check=False, timeout=900)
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
    return run_blender(tmp_path_factory.mktemp("repo"), data, "repo",
                       option_w_identity=OPTION_W_IDENTITY)


#: The panel's option the Blender scenario sets (its CLI flag: --w-identity).
OPTION_W_IDENTITY = 0.01


def assert_close_to_size(got: np.ndarray, want: np.ndarray, V_target: np.ndarray,
                         tolerance: float = 1e-5) -> None:
    """Equal to ``tolerance`` of the target's size (Blender stores float32)."""
    err = np.abs(np.asarray(got, np.float64) - want).max() / bbox_diagonal(V_target)
    assert err < tolerance, err


def cli_frames(folder: Path, data: dict, frames: np.ndarray, cli_dir: Path) -> np.ndarray:
    """``deftransfer transfer`` of the source in each of ``frames`` (Blender's evaluated
    source), by the CLI's correspondence."""
    faces = np.split(data["Fs"], np.cumsum(data["Fs_sizes"])[:-1])
    paths = [write_obj_text(folder / f"f{k}.obj", V, faces)
             for k, V in enumerate(np.asarray(frames, np.float64))]
    cli("transfer", "--poses", *map(str, paths), "--correspondence",
        str(cli_dir / "correspondence.npz"), "--out", str(folder / "out"), "--no-html")
    return np.stack([read_obj(folder / "out" / f"f{k}.obj").V for k in range(len(paths))])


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
    # The summary and the marker checks' warnings (for the changed marker) are reported
    # (and the transfer with a panel option's: 4).
    lines = in_blender["stdout"].splitlines()
    assert lines.count("Info: 3 shape keys transferred from source onto target (the "
                       "deftransfer library)") == 4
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
    want = cli_frames(tmp_path, data, frames, cli_shapes[0])
    assert_close_to_size(in_blender["target_frames"], want, data["Vt"])
    # The PC2 is beside the .blend file and holds exactly those frames.
    pc2 = Path(str(in_blender["pc2"]))
    assert pc2 == in_blender["folder"] / "target.pc2"
    _, cached = pc2_poses(pc2, mesh_from_arrays(data["Vt"], data["Ft"]))
    assert_close_to_size(cached, want, data["Vt"])
    assert in_blender["modifier_first"]


@needs_bpy
def test_a_panel_option_changes_the_transfer_as_its_cli_flag(scene_data, in_blender, tmp_path):
    """The panel's options are the declared ones, at their defaults; w_identity set in the
    panel gives what ``--w-identity`` gives the CLI (a new correspondence: it is one of its
    settings); a text option that does not read says which and why."""
    d, data = scene_data
    assert in_blender["option_names"].tolist() == sorted(
        p.name for p in option_properties.addon_properties())
    assert in_blender["option_defaults"]
    names = [p.name for p in option_properties.addon_properties()]
    assert in_blender["options_drawn"].tolist() == [  # the Options box, closed and open
        "show_options", ",".join(["show_options", *names])]
    assert "the panel's options: fixed: 'x' is not a vertex index" in str(
        in_blender["option_error"])
    cli("correspond", str(d / "source.obj"), str(d / "target.obj"), str(d / "markers.yml"),
        "--out", str(tmp_path), "--no-html", "--w-identity", str(OPTION_W_IDENTITY))
    cli("transfer", "--poses", *(str(d / f"{n}.obj") for n in data["shape_names"]),
        "--shapes", "--correspondence", str(tmp_path / "correspondence.npz"), "--out",
        str(tmp_path), "--no-html")
    want = np.stack([read_obj(tmp_path / f"{n}.obj").V for n in data["shape_names"]])
    assert_close_to_size(in_blender["option_key_co"], want, data["Vt"], tolerance=1e-6)
    assert in_blender["option_correspondences"] == 1
    default = in_blender["key_co"][1:]  # the option changes the result
    assert np.abs(in_blender["option_key_co"] - default).max() > 1e-3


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


def stock_python() -> str | None:
    """A Python with nothing but the bpy module (and what pip installs with it), as a new
    user's Blender has: ``DEFTRANSFER_STOCK_BPY_PYTHON`` (.ci/run makes one)."""
    return os.environ.get("DEFTRANSFER_STOCK_BPY_PYTHON") or None


@pytest.mark.skipif(stock_python() is None, reason="no Python with nothing but bpy: set "
                    "DEFTRANSFER_STOCK_BPY_PYTHON to one (.ci/run makes it: a venv, then "
                    "pip install bpy==5.0.1)")
def test_a_new_user_transfers_in_a_stock_blender_after_one_install(scene_data, cli_shapes,
                                                                   tmp_path):
    d, data = scene_data
    cli("blender", "--out", str(tmp_path))
    home = tmp_path / "home"  # no deftransfer executable anywhere a new user has none
    home.mkdir()
    python = stock_python()
    env = {"HOME": str(home), "USERPROFILE": str(home),
           "PATH": os.pathsep.join([str(Path(python).parent), os.defpath]),
           "PIP_CACHE_DIR": subprocess.run([python, "-m", "pip", "cache", "dir"],
                                           capture_output=True, text=True,
                                           check=False).stdout.strip() or str(home / "cache")}
    for name in ("VIRTUAL_ENV", "CONDA_PREFIX", "PIPX_HOME", "PIPX_BIN_DIR", "XDG_BIN_HOME"):
        env[name] = ""
    got = run_blender(tmp_path / "stock", data, "stock", python=python, env=env,
                      zip=str(tmp_path / ZIP_NAME))
    error = str(got.get("install_error", ""))
    if "could not reach the package index" in error:
        pytest.skip(f"the package index cannot be reached: {error}")
    assert not error, error
    # Before: the panel says what is missing and how to fix it, and Transfer says so too.
    missing = ("no engine: Blender's Python has no SciPy and no deftransfer executable was "
               "found; press Install in the panel")
    assert str(got["status_before"]).startswith(missing)
    assert missing in str(got["refused_before"])
    # The YAML markers loaded without PyYAML.
    np.testing.assert_array_equal(got["loaded"], read_markers(data["markers"]))
    # One step: the install's one line, the library engine active, Blender's own NumPy.
    line = str(got["install_line"])
    assert re.fullmatch(r"scipy \S+, pyyaml \S+, tqdm \S+, plotly \S+(, pymetis \S+)?( and "
                        r"\d+ packages they need)? installed into \S+deftransfer-site-packages "
                        r"in \d+ s", line), line
    assert str(got["status_after"]).startswith("the deftransfer library (SciPy ")
    site = set(got["site"].tolist())
    assert "scipy" in site and "yaml" in site and not [n for n in site if "numpy" in n]
    assert "deftransfer-site-packages" in str(got["scipy"])
    # The transfers equal the CLI's.
    assert_close_to_size(got["key_co"][1:], cli_shapes[1], data["Vt"], tolerance=1e-6)
    want = cli_frames(tmp_path, data, got["source_frames"], cli_shapes[0])
    assert_close_to_size(got["target_frames"], want, data["Vt"], tolerance=1e-6)
    # Uninstall: the folder is gone, and the line says SciPy stays loaded until a restart.
    assert not got["site_after"]
    assert str(got["uninstall_line"]).endswith("SciPy stays loaded until Blender restarts")


def test_the_zip_is_an_add_on_blender_can_read(tmp_path):
    data = addon_zip_bytes()
    assert data == addon_zip_bytes()  # deterministic
    path = tmp_path / ZIP_NAME
    path.write_bytes(data)
    with zipfile.ZipFile(path) as archive:
        names = archive.namelist()
        init = archive.read(f"{ADDON_NAME}/__init__.py")
    assert {f"{ADDON_NAME}/{m}.py" for m in ("__init__", "operators", "props", "ui",
                                              "install")} <= set(names)
    assert {f"{ADDON_NAME}/vendor/deftransfer/io/{m}.py" for m in ("markers", "yaml_subset")
            } <= set(names)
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


# The Install button and the engine's status, without Blender (install.py and engine.py
# import no bpy). -------------------------------------------------------------------------


def test_the_install_button_installs_deftransfers_requirements_but_numpy():
    import tomllib

    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    assert list(install.REQUIREMENTS) == [r for r in declared if not r.startswith("numpy")]
    names = {re.split(r"[<>=;! ]", r, maxsplit=1)[0] for r in install.REQUIREMENTS}
    assert names == set(install.IMPORTS)
    # Their markers decided for the platform (the command to run by hand stays plain).
    assert install.requirements_here("linux")[-1] == "pymetis>=2025.2"
    assert "pymetis" not in " ".join(install.requirements_here("win32"))


@pytest.fixture
def offline_pip(monkeypatch, tmp_path):
    """pip with no configuration and no wheels at hand (find-links: an empty folder)."""
    (tmp_path / "no-wheels").mkdir()
    monkeypatch.setenv("PIP_CONFIG_FILE", os.devnull)
    monkeypatch.setenv("PIP_FIND_LINKS", str(tmp_path / "no-wheels"))
    monkeypatch.delenv("PIP_EXTRA_INDEX_URL", raising=False)
    monkeypatch.delenv("PIP_CONSTRAINT", raising=False)


def assert_nothing_left(parent: Path, *kept: str) -> None:
    assert sorted(p.name for p in parent.iterdir()) == sorted(kept)


@pytest.mark.parametrize(("env", "numpy_version", "said"), [
    pytest.param({"PIP_INDEX_URL": "http://127.0.0.1:9/simple"}, None,
                 r"pip could not reach the package index \(no network, or a proxy in the way\)",
                 id="no-network"),
    pytest.param({"PIP_NO_INDEX": "1"}, "0.0.1",
                 r"no release fits Blender's NumPy 0\.0\.1 and Python 3\.\d+ \(.*requirement",
                 id="version-conflict"),
])
def test_a_failed_install_says_why_and_the_command_and_keeps_what_was_there(
        offline_pip, monkeypatch, tmp_path, env, numpy_version, said):
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    folder = tmp_path / "scripts" / install.SITE_NAME
    folder.mkdir(parents=True)
    (folder / "earlier.txt").write_text("an earlier install")
    with pytest.raises(install.InstallError) as err:
        install.install(folder, numpy_version=numpy_version)
    message = str(err.value)
    assert "\n" not in message
    assert re.match(rf"installing SciPy failed: {said}.*; run by hand: \S+ -I -u -m pip install "
                    rf"--target {re.escape(str(folder))} ", message), message
    assert "'scipy>=1.9'" in message and "numpy==" in message  # the whole command, quoted
    assert_nothing_left(folder.parent, install.SITE_NAME)  # no staging folder left
    assert (folder / "earlier.txt").read_text() == "an earlier install"


def test_a_site_folder_that_cannot_be_written_is_said_in_one_line(tmp_path):
    (tmp_path / "scripts").write_text("a file where the folder should be")
    with pytest.raises(install.InstallError, match=r"^cannot write \S+scripts \(.+\); make it "
                                                   r"writable, or run by hand: \S+ -I -u -m pip "
                                                   r"install --target "):
        install.install(tmp_path / "scripts" / install.SITE_NAME, numpy_version="1.26.4")


FAKE_PIP = '''#!{python}
"""Blender's Python as the install sees it: ``-m pip install --target DIR`` puts {what}
there (and a NumPy, as pip does); anything else runs the real Python without its
site-packages (a Python whose only SciPy is the one installed)."""
import os, sys
args = sys.argv[1:]
if args[:4] == ["-I", "-u", "-m", "pip"]:
    target = args[args.index("--target") + 1]
    print("Collecting scipy>=1.9")
    print("Installing collected packages: numpy, scipy")
    for name, version, body in [("scipy", "1.99.0", {body!r}), ("numpy", "1.26.4", ""),
                                ("PyYAML", "6.0.9", "")]:
        module = "yaml" if name == "PyYAML" else name
        os.makedirs(os.path.join(target, f"{{name}}-{{version}}.dist-info"))
        for sub in ("", "sparse", "sparse/linalg"):
            os.makedirs(os.path.join(target, module, sub), exist_ok=True)
            with open(os.path.join(target, module, sub, "__init__.py"), "w") as f:
                f.write("" if sub else body)
    sys.exit(0)
os.execv(sys.executable, [sys.executable, "-S", *args])
'''


posix_only = pytest.mark.skipif(os.name == "nt", reason="the stand-in Python is a script run "
                                "by its #! line (POSIX only)")


def fake_python(folder: Path, scipy_body: str = "") -> str:
    path = folder / "python"
    path.write_text(FAKE_PIP.format(python=sys.executable, what="a fake SciPy",
                                    body=scipy_body))
    path.chmod(0o755)
    return str(path)


@posix_only
def test_an_install_moves_in_whole_without_numpy_then_uninstalls(tmp_path, monkeypatch):
    folder = tmp_path / "scripts" / install.SITE_NAME
    folder.mkdir(parents=True)
    (folder / "older.txt").write_text("the install before")
    monkeypatch.setattr(sys, "path", list(sys.path))
    monkeypatch.delitem(sys.modules, "scipy", raising=False)  # a first install
    lines: list[str] = []
    said = install.install(folder, python=fake_python(tmp_path), numpy_version="1.26.4",
                           on_line=lines.append)
    assert re.fullmatch(rf"scipy 1\.99\.0, pyyaml 6\.0\.9 installed into {re.escape(str(folder))}"
                        r" in \d+ s", said), said
    assert "Collecting scipy>=1.9\n" in lines
    # Replaced whole: the older install gone, Blender's NumPy not shadowed.
    assert sorted(p.name for p in folder.iterdir()) == [
        "PyYAML-6.0.9.dist-info", "scipy", "scipy-1.99.0.dist-info", "yaml"]
    assert (folder / "scipy" / "sparse" / "linalg" / "__init__.py").is_file()
    assert_nothing_left(folder.parent, install.SITE_NAME)
    # An install cut short a day ago and an uninstall Windows held are cleared; an
    # install under way (another Blender's) is not.
    cut_short, under_way = (folder.with_name(f".{install.SITE_NAME}-{k}") for k in "ab")
    held = folder.with_name(f".{install.SITE_NAME}-old-1-2")
    for leftover in (cut_short, under_way, held):
        leftover.mkdir()
    os.utime(cut_short, (time.time() - 2 * 86400,) * 2)
    assert install.use_site(folder) and sys.path[-1] == str(folder)
    assert_nothing_left(folder.parent, install.SITE_NAME, under_way.name)
    assert install.uninstall(folder) == f"removed {folder}"  # SciPy was not loaded
    assert str(folder) not in sys.path and not folder.exists()
    # A reinstall with SciPy loaded says to restart, as Uninstall does.
    monkeypatch.setitem(sys.modules, "scipy", sys)
    said = install.install(folder, python=fake_python(tmp_path), numpy_version="1.26.4")
    assert said.endswith(" s; restart Blender to use them (the SciPy it loaded already stays "
                         "until then)")
    assert install.uninstall(folder).endswith("; SciPy stays loaded until Blender restarts")
    assert install.uninstall(folder) == f"nothing to uninstall: {folder} is not there"


@posix_only
def test_an_install_that_does_not_import_is_not_moved_in(tmp_path):
    folder = tmp_path / "scripts" / install.SITE_NAME
    python = fake_python(tmp_path, "raise ImportError('numpy.core.multiarray failed to import')")
    with pytest.raises(install.InstallError, match=r"SciPy was installed but does not import "
                       r"beside Blender's NumPy 1\.26\.4 \(ImportError: numpy\.core\.multiarray "
                       r"failed to import\); run by hand: "):
        install.install(folder, python=python, numpy_version="1.26.4")
    assert_nothing_left(folder.parent)


@posix_only
def test_an_executable_older_than_the_add_on_is_told_to_update(tmp_path):
    """A flag the executable does not know (argparse's error) is one line that says to
    update it; its other errors are as it says them."""
    exe = tmp_path / "deftransfer"
    V, F = icosphere(1)
    mesh = mesh_from_arrays(V, F)
    for said, want in (("unrecognized arguments: --w-new 1",
                        r"unrecognized arguments: --w-new 1; it is older than the add-on "
                        rf"\(deftransfer {re.escape(__version__)}\): update it \(pip install -U "
                        r"deftransfer\)$"),
                       ("x.obj: no such file", r"x\.obj: no such file$")):
        exe.write_text(f"#!/bin/sh\necho 'usage: deftransfer ...' >&2\n"
                       f"echo 'deftransfer: error: {said}' >&2\nexit 2\n")
        exe.chmod(0o755)
        with pytest.raises(DeftransferError, match=r"^deftransfer correspond failed: " + want):
            engine.ExecutableEngine(str(exe)).correspond(
                mesh, mesh, np.array([[0, 0], [1, 1], [2, 2]]), tmp_path / "c",
                engine.Messages())


def test_the_install_runs_this_python_not_the_first_on_path():
    python = install.blender_python()
    done = subprocess.run([python, "-I", "-c", "import sys; print(sys.prefix)"],
                          capture_output=True, text=True, check=True)
    assert done.stdout.strip() == sys.prefix


@pytest.mark.parametrize("where", [
    ".local/bin", ".local/share/pipx/venvs/deftransfer/bin", ".local/pipx/venvs/deftransfer/bin",
    ".local/share/uv/tools/deftransfer/bin", ".venv/bin", ".virtualenvs/deftransfer/bin",
    "$VIRTUAL_ENV/bin", "$PIPX_HOME/venvs/deftransfer/bin", "$WORKON_HOME/deftransfer/bin"])
def test_the_executable_is_found_where_pipx_uv_and_venvs_put_it(tmp_path, where):
    home = tmp_path / "home"
    environ = {"PATH": str(tmp_path / "empty")}
    if os.name == "nt" and where != ".local/bin":  # a venv's bin folder there
        where = where[:-len("bin")] + "Scripts"
    if where.startswith("$"):
        variable, _, where = where[1:].partition("/")
        environ[variable] = str(tmp_path / variable)
        folder = tmp_path / variable / where
    else:
        folder = home / where
    folder.mkdir(parents=True)
    exe = folder / ("deftransfer.exe" if os.name == "nt" else "deftransfer")
    exe.write_text("#!/bin/sh\n")
    if os.name != "nt":  # Windows has no executable bit
        assert engine.find_executable(home=home, environ=environ) is None
    exe.chmod(0o755)
    assert engine.find_executable(home=home, environ=environ) == str(exe)
    assert engine.find_executable(home=tmp_path / "elsewhere",
                                  environ={"PATH": str(tmp_path / "empty")}) is None


def test_the_status_says_which_engine_or_what_is_missing(monkeypatch, tmp_path):
    monkeypatch.setattr(engine, "library_available", lambda: False)
    monkeypatch.setattr(engine, "find_executable", lambda setting="": None)
    none = engine.engine_status("AUTO")
    assert not none.ready and none.text == (
        "no engine: Blender's Python has no SciPy and no deftransfer executable was found; "
        "press Install in the panel (SciPy into Blender's Python, about a minute), or pip "
        "install deftransfer and set its executable in the add-on's preferences")
    with pytest.raises(DeftransferError, match="^no engine: Blender's Python has no SciPy"):
        engine.engine_for("AUTO")
    assert engine.engine_status("LIBRARY").text.startswith("the library engine needs SciPy")
    assert engine.engine_status("AUTO", "/no/such/deftransfer").text.startswith(
        "no deftransfer executable at /no/such/deftransfer (the add-on's preferences)")
    monkeypatch.setattr(engine, "find_executable", lambda setting="": "/opt/bin/deftransfer")
    found = engine.engine_status("AUTO")
    assert found.ready and found.text == "the deftransfer executable /opt/bin/deftransfer"
    monkeypatch.setattr(engine, "library_available", lambda: True)
    assert engine.engine_status("AUTO").text.startswith("the deftransfer library (SciPy ")
    assert engine.engine_status("EXECUTABLE").engine == "EXECUTABLE"


@pytest.fixture(scope="module")
def cli_arkit(arkit_head) -> tuple[list[str], np.ndarray]:
    """``deftransfer arkit`` on the head (the ``arkit_head`` fixture's run), as .npz
    shapes."""
    from deftransfer.io import npz_poses

    names, frames = npz_poses(arkit_head / "out" / "head.npz",
                              read_obj(arkit_head / "head.obj"))
    return list(names), np.asarray(frames)


@needs_bpy
def test_the_arkit_button_makes_the_clis_shapes_and_updates_a_clashing_key(
        scene_data, cli_arkit, in_blender):
    """"ARKit Shapes from Template" on the active mesh equals deftransfer arkit; its shape
    key jawOpen is updated in place (not doubled), and the report says so; it uses the
    template's correspondence kept for this head and markers (the CLI's, put where a
    first press keeps it); a marker file that is not there is one line."""
    d, data = scene_data
    names, want = cli_arkit
    got = in_blender["arkit_names"].tolist()
    assert got[:3] == ["Basis", "jawOpen", "smirk"]  # the ones there first, in place
    assert sorted(got[3:]) == sorted(n for n in names if n != "jawOpen")
    assert got.count("jawOpen") == 1 and len(got) == len(names) + 2
    co = dict(zip(got, in_blender["arkit_co"], strict=True))
    np.testing.assert_array_equal(co["Basis"], np.float32(data["head_V"]))
    assert_close_to_size(np.stack([co[n] for n in names]), want, data["head_V"])
    assert np.abs(co["jawOpen"] - co["Basis"]).max() > 1e-3  # the template's jawOpen now
    lines = in_blender["stdout"].splitlines()
    assert "Info: 16 shapes from the template (ARKit names) onto head (the deftransfer " \
        "library)" \
        in lines, lines[-20:]
    assert "Warning: head: 1 shape keys of those names were there and are updated in " \
        "place: jawOpen" in lines
    assert f"Info: {engine.TEMPLATE_REUSED}" in lines
    (error,) = in_blender["arkit_errors"].tolist()
    assert "missing.yml: not a marker file; choose the one deftransfer markers --template " \
        "arkit saved" in error
    assert in_blender["arkit_icon"]


def test_the_executable_engine_makes_the_arkit_shapes_of_the_cli(scene_data, cli_arkit,
                                                                 arkit_head, tmp_path):
    """Without the library in Blender, the button runs ``deftransfer arkit`` (no bpy
    here: the engine alone): the same shapes, the template's notes in the report, the
    template's correspondence kept in the folder; pressed again, that one is reused (the
    same shapes, to the bit) and said so."""
    import shutil

    exe = shutil.which("deftransfer")
    if exe is None:
        pytest.skip("no deftransfer executable on PATH")
    _, data = scene_data
    head, folder = read_obj(arkit_head / "head.obj"), tmp_path / "kept"
    presses = []
    for _ in range(2):
        messages = engine.Messages()
        presses.append((*engine.ExecutableEngine(exe).arkit(
            head, Path(data["head_markers"]), folder, names="arkit", messages=messages),
            messages.lines))
    (names, got, said), (names_again, got_again, said_again) = presses
    assert names == names_again == cli_arkit[0]
    assert_close_to_size(got, cli_arkit[1], data["head_V"], 1e-7)  # (the OBJ it reads)
    assert ("INFO", "the template lacks 36 of the set: " + ", ".join(
        n for n in ARKIT_NAMES if n not in names)) in said
    assert (folder / "correspondence.npz").is_file()
    assert ("INFO", engine.TEMPLATE_REUSED) not in said
    assert ("INFO", engine.TEMPLATE_REUSED) in said_again
    np.testing.assert_array_equal(got_again, got)


# The panel's options (option_properties.py imports no bpy) -----------------------------


def test_the_panels_options_are_the_declared_ones_the_add_on_takes():
    """Every option of the groups the add-on takes is a property of that name (but those
    left out, with why in option_properties), and an option added to a group is one too,
    of the kind its declaration says; untouched, they are the declared defaults."""
    from deftransfer.options import Flag, option, option_fields, positive, vertex_pair
    from deftransfer.options import listed as listed_
    from deftransfer.settings import Constraints, Settings

    names = [p.name for p in option_properties.addon_properties()]
    assert names == [f.name for f in option_fields(Settings)] + [
        f.name for f in option_fields(Constraints) if f.name not in ("rigid", "not_rigid")]
    assert "name" not in names  # (a Blender PropertyGroup's own)
    assert option_properties.options_from(option_properties.defaults())[0] == Settings()
    import dataclasses

    @dataclasses.dataclass(frozen=True)
    class Grown:
        size: float = option(2.0, "how big", flags=(Flag("--size", parse=positive),))
        pairs: tuple = option((), "pairs", flags=(Flag("--pairs", parse=listed_(vertex_pair),
                                                       metavar="S:T"),))
        loud: bool | None = option(None, "say more", flags=(Flag("--loud", const=True),
                                                            Flag("--no-loud", const=False)))

    made = {p.name: p for p in option_properties.properties(Grown)}
    assert [(n, p.kind, p.default) for n, p in made.items()] == [
        ("size", "float", 2.0), ("pairs", "text", ""), ("loud", "switch", "DEFAULT")]
    assert made["pairs"].parse("1:2, 3:4") == [(1, 2), (3, 4)]
    assert made["size"].description == "how big (default 2)"


def test_a_panel_option_that_does_not_read_or_check_is_one_line():
    values = {**option_properties.defaults(), "w_closest": "0, ten"}
    with pytest.raises(DeftransferError, match=r"^the panel's options: w_closest: expected "
                       r"comma-separated weights like 0,10,50,250, got '0, ten'$"):
        option_properties.options_from(values)
    values = {**option_properties.defaults(), "rotation": "sideways"}
    with pytest.raises(DeftransferError, match=r"^the panel's options: setting rotation: "):
        option_properties.options_from(values)


def test_both_engines_transfer_with_the_panels_options_as_the_cli(scene_data, cli_shapes,
                                                                  tmp_path):
    """The panel's options (a weight of the correspondence, constraints, still set off)
    give the library engine and the executable (as flags) what the same flags give
    ``deftransfer correspond`` and ``transfer``."""
    import shutil

    d, data = scene_data
    values = {**option_properties.defaults(), "w_identity": 0.01, "fixed": "0, 5,7",
              "still": "OFF"}
    settings, constraints = option_properties.options_from(values)
    cli("correspond", str(d / "source.obj"), str(d / "target.obj"), str(d / "markers.yml"),
        "--out", str(tmp_path / "cli"), "--no-html", "--w-identity", "0.01")
    cli("transfer", "--poses", *(str(d / f"{n}.obj") for n in data["shape_names"]),
        "--shapes", "--fixed", "0,5,7", "--no-still", "--correspondence",
        str(tmp_path / "cli" / "correspondence.npz"), "--out", str(tmp_path / "cli"),
        "--no-html")
    want = np.stack([read_obj(tmp_path / "cli" / f"{n}.obj").V for n in data["shape_names"]])
    assert np.abs(want - cli_shapes[1]).max() > 1e-2  # (the options change the result)
    engines = [engine.LibraryEngine()]
    exe = shutil.which("deftransfer")
    if exe is not None:  # (without one: the library's alone)
        engines.append(engine.ExecutableEngine(exe))
    source, target = read_obj(d / "source.obj"), read_obj(d / "target.obj")
    for k, compute in enumerate(engines):
        folder, messages = tmp_path / f"engine-{k}", engine.Messages()
        compute.correspond(source, target, read_markers(data["markers"]), folder, messages,
                           settings=settings)
        got = compute.transfer(folder, data["shapes"], shapes=True, messages=messages,
                               constraints=constraints)
        assert_close_to_size(got, want, data["Vt"], tolerance=1e-7)  # (OBJ digits)
        np.testing.assert_array_equal(got[:, [0, 5, 7]], np.broadcast_to(
            data["Vt"][[0, 5, 7]], (len(got), 3, 3)))


def test_the_arkit_buttons_options_are_template_options_declared():
    """The ARKit button has a property per option of TemplateOptions (deftransfer arkit's
    --names), made from its declaration, and reads back as that group."""
    from deftransfer.options import option_fields
    from deftransfer.settings import TEMPLATE_NAMES, TemplateOptions

    made = option_properties.template_properties()
    assert [p.name for p in made] == [f.name for f in option_fields(TemplateOptions)]
    (names,) = made
    assert (names.kind, names.default, names.items) == ("enum", "arkit", TEMPLATE_NAMES)
    assert "ARKit's 52" in names.description
    assert option_properties.template_from({"names": "ict"}) == TemplateOptions(names="ict")
    with pytest.raises(DeftransferError, match=r"^the ARKit button's options: names: "
                       r"expected one of arkit, ict, found 'face'$"):
        option_properties.template_from({"names": "face"})


@needs_bpy
def test_the_arkit_button_in_blender_has_the_declared_options(in_blender):
    want = [f"{p.name}={p.default}:{','.join(p.items)}"
            for p in option_properties.template_properties()]
    assert in_blender["arkit_options"].tolist() == want

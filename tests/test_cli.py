import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import (
    ROOT,
    assert_fails_cleanly,
    assert_one_line_error,
    icosphere,
    imported_by_cli,
    put,
    run_cli,
    snapshot,
    write_obj_text,
)

from deftransfer.cli import main
from deftransfer.errors import MeshError
from deftransfer.io import load_correspondence, npz_bytes, read_obj
from deftransfer.similarity import axis_rotation


@pytest.mark.parametrize("markers", ["markers.yml", "markers.txt", "markers.cons"])
def test_correspond_then_transfer(job, tmp_path, capsys, monkeypatch, markers):
    out = tmp_path / "out"
    monkeypatch.chdir(job)  # relative paths in, then transfer from elsewhere
    code, stdout, err = run_cli(["correspond", "src.obj", "tgt.obj", markers, "--out", str(out),
                             "--no-html", "-q"], capsys)
    assert code == 0, err
    assert "triangle pairs" in stdout
    # Every marker format gives the same pairs (the identity on the icosahedron's corners).
    np.testing.assert_array_equal(load_correspondence(out / "correspondence.npz").markers,
                                  [[i, i] for i in (0, 1, 2, 3, 7)])
    monkeypatch.chdir(tmp_path)  # works from any working directory
    code, stdout, err = run_cli(["transfer", "--poses", str(job / "poses" / "p1.obj"),
                             str(job / "poses" / "p2.obj"), "--out", str(out), "--no-html",
                             "-q"], capsys)
    assert code == 0, err
    assert "2 poses" in stdout
    for name in ("p1", "p2"):
        mesh = read_obj(out / f"{name}.obj")
        assert mesh.V.shape == (642, 3) and np.isfinite(mesh.V).all()
        assert (out / f"{name}.obj").read_text().startswith("# deftransfer")


def test_run_writes_the_correspondence_and_every_pose(job, tmp_path, capsys):
    code, stdout, err = run_cli(["run", str(job / "job.yml"), "--out", str(tmp_path / "o"),
                                 "--no-html", "-q"], capsys)
    assert code == 0, err
    assert "done in" in stdout
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["correspondence.npz",
                                                                   "p1.obj", "p2.obj"]


def test_usage_errors_are_argparse_errors_exit_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["correspond", "src.obj"])
    assert exc.value.code == 2
    assert "deftransfer: error:" in capsys.readouterr().err


def test_transfer_without_poses_of_an_obj_source_says_to_give_them(inputs, tmp_path, capsys):
    import shutil

    shutil.copytree(inputs / "corr", tmp_path / "corr")
    code, _, err = run_cli(["transfer", "--out", tmp_path / "corr"], capsys)
    assert code != 0 and err.count("\n") == 1
    assert err.startswith("deftransfer: error: no poses given; give the source poses to "
                          "transfer (without poses, only a glb, USD or FBX source "
                          "reference's shape keys can be the poses) with --poses FILE")


def test_debug_shows_traceback(tmp_path, capsys):
    code, _, err = run_cli(["correspond", str(tmp_path / "a.obj"), str(tmp_path / "b.obj"),
                        str(tmp_path / "m.yml"), "--debug"], capsys)
    assert code == 2 and "Traceback" in err


def test_settings_file_and_flags_are_recorded(job, tmp_path, capsys):
    (job / "s.yml").write_text("settings:\n  w_identity: 0.01\n  closest_point: vertex\n")
    out = tmp_path / "out"
    assert main(["correspond", str(job / "src.obj"), str(job / "tgt.obj"), str(job / "markers.yml"),
                 "--out", str(out), "--no-html", "-q", "--settings", str(job / "s.yml"),
                 "--solver", "splu"]) == 0
    from deftransfer.io import load_correspondence

    settings = load_correspondence(out / "correspondence.npz").settings
    assert settings.w_identity == 0.01 and settings.closest_point == "vertex"
    assert settings.solver == "splu"
    (job / "bad.yml").write_text("settings:\n  w_idnetity: 0.01\n")
    capsys.readouterr()
    code, _, err = run_cli(["correspond", str(job / "src.obj"), str(job / "tgt.obj"),
                        str(job / "markers.yml"), "--out", str(out), "--settings",
                        str(job / "bad.yml")], capsys)
    assert code == 2 and "unknown setting 'w_idnetity'" in err


def test_pair_weight_is_recorded_and_transfer_uses_it_unless_overridden(job, tmp_path, capsys):
    from deftransfer import Transfer
    from deftransfer.io import load_correspondence

    out = tmp_path / "out"
    (job / "s.yml").write_text("settings:\n  pair_weight: area\n")
    pose = job / "poses" / "p1.obj"
    for how in (["--settings", str(job / "s.yml")], ["--pair-weight", "area"]):
        code, _, err = run_cli(["correspond", str(job / "src.obj"), str(job / "tgt.obj"),
                            str(job / "markers.yml"), "--out", str(out), "--no-html", "-q",
                            *how], capsys)
        assert code == 0, err
        stored = load_correspondence(out / "correspondence.npz")
        assert stored.settings.pair_weight == "area"
    expected = {}
    for weight in ("count", "area"):
        expected[weight] = Transfer(
            V_source=stored.V_source, F_source=stored.F_source, V_target=stored.V_target,
            F_target=stored.F_target, pairs=stored.pairs, markers=stored.markers,
            similarity=stored.similarity, pair_weight=weight,
        ).transfer(read_obj(pose).V)
    assert np.abs(expected["area"] - expected["count"]).max() > 1e-4
    for flag, weight in (([], "area"), (["--pair-weight", "count"], "count")):
        code, stdout, err = run_cli(["transfer", "--poses", str(pose), "--out", str(out),
                                 "--no-html", "-q", *flag], capsys)
        assert code == 0, err
        assert ("pairs weighted by area" in stdout) == (weight == "area")
        np.testing.assert_allclose(read_obj(out / "p1.obj").V, expected[weight], atol=1e-6)
    code, _, err = run_cli(["run", str(job / "job.yml"), "--out", str(tmp_path / "run"),
                        "--no-html", "-q", "--pair-weight", "area"], capsys)
    assert code == 0, err
    assert load_correspondence(tmp_path / "run" / "correspondence.npz").settings.pair_weight \
        == "area"
    np.testing.assert_allclose(read_obj(tmp_path / "run" / "p1.obj").V, expected["area"],
                               atol=1e-6)


def test_a_bad_pair_weight_is_one_line(job, tmp_path, capsys):
    (job / "bad.yml").write_text("settings:\n  pair_weight: volume\n")
    code, _, err = run_cli(["correspond", str(job / "src.obj"), str(job / "tgt.obj"),
                        str(job / "markers.yml"), "--out", str(tmp_path / "out"), "--settings",
                        str(job / "bad.yml")], capsys)
    assert code == 2 and "setting pair_weight: expected 'count' or 'area', found 'volume'" in err
    with pytest.raises(SystemExit) as exc:
        main(["transfer", "--poses", str(job / "poses" / "p1.obj"), "--pair-weight", "volume"])
    assert exc.value.code == 2 and "invalid choice: 'volume'" in capsys.readouterr().err


def test_configs_point_into_models():
    import os

    import yaml

    from deftransfer.io import read_config

    # The data configs' files exist only after scripts/get_data.py: check their paths only.
    configs = sorted((ROOT / "configs").glob("*.yaml"))
    assert configs, ROOT / "configs"
    for path in configs:
        cfg = yaml.safe_load(path.read_text())
        paths = [cfg["source"]["reference"], cfg["target"]["reference"], cfg["markers"],
                 *cfg["source"]["poses"], *(cfg["target"].get("poses") or [])]
        for p in paths:
            full = os.path.normpath(path.parent / p)
            assert full.startswith(str(ROOT / "models") + os.sep), (path.name, p)
    demo = read_config(ROOT / "deftransfer" / "demo" / "demo.yaml")
    assert demo.source_reference.is_file() and len(demo.source_poses) >= 12
    assert all(p.is_file() for p in demo.source_poses) and len(demo.markers) >= 20
    assert [p.name for p in demo.source_poses][:3] == ["walk_00.obj", "walk_01.obj",
                                                        "walk_02.obj"]


def test_demo_runs_from_any_folder_and_view_finds_it(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, stdout, err = run_cli(["demo", "--out", "d", "-q", "--no-html"], capsys)
    assert code == 0, err
    assert len(list((tmp_path / "d").glob("walk_*.obj"))) == 16
    code, _, err = run_cli(["view", "d"], capsys)
    assert code == 2 and "no results page here" in err


def test_index_keeps_poses_of_earlier_transfers(inputs, tmp_path, capsys):
    import shutil

    out = shutil.copytree(inputs / "corr", tmp_path / "out")  # a correspondence, no pages
    for pose in ("p1", "p2"):
        assert main(["transfer", "--poses", str(inputs / f"{pose}.obj"), "--out",
                     str(out), "-q"]) == 0
    index = (out / "index.html").read_text()
    assert 'href="p2.html"' in index and 'href="p1.html"' in index
    assert "p1 (earlier transfer)" in index


@pytest.mark.parametrize("argv", [["--version"], ["--help"], ["correspond", "--help"],
                                  ["transfer", "--help"]])
def test_version_and_help_import_no_numpy_scipy_or_plotly(argv, tmp_path):
    # They answer at once: NumPy and SciPy are imported by what computes, plotly by what
    # draws pages (docs/benchmarks.md, "Start-up").
    modules = imported_by_cli(argv, tmp_path / "modules.txt")
    assert "deftransfer.cli" in modules
    assert not {"numpy", "scipy", "plotly"} & modules


def test_transfer_with_vertex_constraints(job, tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = run_cli(["correspond", str(job / "src.obj"), str(job / "tgt.obj"),
                        str(job / "markers.yml"), "--out", str(out), "--no-html", "-q"], capsys)
    assert code == 0, err
    source = read_obj(job / "src.obj")
    pose = source.V.copy()
    pose[source.V[:, 1] > 0.3] += [0.0, 0.15, 0.05]  # the top moves, the bottom stays
    write_obj_text(job / "top.obj", pose, source.F)
    code, stdout, err = run_cli(["transfer", "--poses", str(job / "top.obj"), "--out", str(out),
                             "--no-html", "-q", "--follow", "4:9", "--fixed", "11,12",
                             "--still"], capsys)
    assert code == 0, err
    target = read_obj(job / "tgt.obj").V
    result = read_obj(out / "top.obj").V
    # fixed: at rest; follow: target vertex 9 moves as source vertex 4, scaled and turned;
    # still: the bottom stays at rest (OBJ results to their printed precision).
    np.testing.assert_allclose(result[[11, 12]], target[[11, 12]], atol=1e-7)
    similarity = load_correspondence(out / "correspondence.npz").similarity
    np.testing.assert_allclose(result[9] - target[9],
                               similarity.apply_vectors(pose[4] - source.V[4]), atol=1e-7)
    assert "(+1 for poses' still vertices)" in stdout
    at_rest = (np.abs(result - target) < 1e-7).all(axis=1)
    at_rest[[11, 12]] = False  # fixed, wherever they are
    assert at_rest[target[:, 1] < -0.8].all() and not at_rest[target[:, 1] > 1.2].any()
    with pytest.raises(SystemExit) as exc:
        main(["transfer", "--poses", str(job / "poses" / "p1.obj"), "--follow", "4-9"])
    assert exc.value.code == 2 and "expected SOURCE:TARGET" in capsys.readouterr().err


def test_run_constraint_flags_before_the_config_and_switching_them_off(job, tmp_path, capsys):
    source = read_obj(job / "src.obj")
    top = source.V.copy()
    top[source.V[:, 1] > 0.3] += [0.0, 0.15, 0.05]  # the top moves, the bottom stays
    write_obj_text(job / "top.obj", top, source.F)
    config = job / "job.yml"
    config.write_text(config.read_text().replace("poses/p2.obj", "top.obj")
                      + "constraints: {fixed: [11]}\n")
    target = read_obj(job / "tgt.obj").V
    bottom = target[:, 1] < -0.8
    close = dict(atol=1e-7)  # OBJ files keep 8 significant digits here

    def run(name, *flags):
        """The results for p1 (a bend: every vertex moves) and for top."""
        code, _, err = run_cli(["run", *flags, str(config), "--out", str(tmp_path / name),
                                "--no-html", "-q"], capsys)
        assert code == 0, err
        return [read_obj(tmp_path / name / f"{pose}.obj").V for pose in ("p1", "top")]

    bent, raised = run("a", "--still", "--fixed", "12")
    np.testing.assert_allclose(bent[12], target[12], **close)  # the flag replaces the config's
    assert not np.allclose(bent[11], target[11], **close)
    np.testing.assert_allclose(raised[bottom], target[bottom], **close)  # --still is taken too
    bent, raised = run("b", "--no-constraints")
    assert not np.allclose(bent[11], target[11], **close)
    assert not np.allclose(raised[bottom], target[bottom], **close)
    bent, raised = run("c")
    np.testing.assert_allclose(bent[11], target[11], **close)
    assert not np.allclose(raised[bottom], target[bottom], **close)


def test_demo_runs_after_a_plain_install(tmp_path):
    """``pip install .`` (not editable) ships the demo's models and config in the package."""
    import os
    import shutil
    import sys

    from helpers import ROOT

    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".git", "build", "*.egg-info", "__pycache__", "models", "docs", ".pytest_cache"))
    site = tmp_path / "site"
    # pip builds in an isolated environment, fetching the build backend from the index.
    built = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                            "--no-compile", "--disable-pip-version-check",
                            "--target", str(site), str(src)], capture_output=True, text=True)
    if built.returncode != 0:
        if "setuptools" in built.stderr and ("connection" in built.stderr.lower()
                                             or "No matching distribution" in built.stderr):
            pytest.skip("pip cannot fetch setuptools to build the package (no network)")
        raise AssertionError(built.stderr)
    shutil.rmtree(src)  # nothing may be read from the source tree
    env = {**os.environ, "PYTHONPATH": str(site)}
    done = subprocess.run([sys.executable, "-m", "deftransfer", "demo", "--out", "d", "-q"],
                          cwd=tmp_path, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert str(site) in subprocess.run(
        [sys.executable, "-c", "import deftransfer; print(deftransfer.__file__)"],
        cwd=tmp_path, env=env, capture_output=True, text=True, check=True).stdout
    assert len(list((tmp_path / "d").glob("walk_*.obj"))) == 16
    assert "12 fps" in (tmp_path / "d" / "animation.html").read_text()


@pytest.mark.parametrize(("command", "says"), [
    ("demo", "Transfer the bundled demo's 16-pose walk"),
    ("view", "Print the path of a results folder's DIR/index.html"),
    ("markers", "click a vertex on each to add a marker pair"),
    ("batch", "Run a batch manifest (a source, its clips, the targets; paths relative"),
])
def test_every_command_help_has_a_description(capsys, command, says):
    with pytest.raises(SystemExit) as done:
        main([command, "--help"])
    assert done.value.code == 0
    assert says in " ".join(capsys.readouterr().out.split())


def test_correspond_says_when_it_snaps_the_rotation_and_how_to_keep_the_fit(job, tmp_path,
                                                                           capsys):
    tgt = read_obj(job / "tgt.obj")
    turn = axis_rotation("x90") @ axis_rotation("z10")  # a Z-up export, tilted 10 deg
    write_obj_text(job / "turned.obj", tgt.V @ turn.T, tgt.F)
    args = ["correspond", str(job / "src.obj"), str(job / "turned.obj"), str(job / "markers.yml"),
            "--out", str(tmp_path / "o"), "--no-html", "-q"]
    code, out, err = run_cli([*args, "--strict"], capsys)  # a note is no warning
    assert code == 0, err
    assert "rotation 90.0 deg about x (axis-aligned; the markers' fit" in out
    (note,) = err.splitlines()
    assert note.startswith("deftransfer: note: ") and "deg away" in note
    assert note.endswith("keep the fit with rotation: markers (--rotation markers)")
    code, out, err = run_cli([*args, "--rotation", "markers"], capsys)
    assert code == 0 and err == ""
    assert "(the markers' fit)" in out
    code, out, err = run_cli([*args, "--rotation", "z10,x90"], capsys)
    assert code == 0 and err == ""
    assert "(given as z10,x90; the markers' fit" in out
    code, out, err = run_cli([*args, "--rotation", "up"], capsys)
    assert code == 2 and out == ""
    assert err.startswith("deftransfer: error: setting rotation: expected 'auto', 'markers', "
                          "'none' or turns such as 'x90'")


# --------------------------------------------------------------------------------------
# Must fail cleanly: one CLI run per kind of message (each reader's own table of bad
# inputs is pinned once, through the library, in its module's test file)


def stale_correspondence(inputs: Path, path: Path) -> Path:
    """The good correspondence, recorded for a target whose bytes differ from tgt.obj's."""
    with np.load(inputs / "corr" / "correspondence.npz") as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"][()]))
    meta["target_sha256"] = "0" * 64
    arrays["meta"] = np.array(json.dumps(meta))
    path.write_bytes(npz_bytes(**arrays))
    return path


def failing_run(inputs: Path, tmp: Path, kind: str) -> list:
    """The CLI arguments (all but --out) of a run that fails in the way ``kind`` says."""
    src, tgt, markers = inputs / "src.obj", inputs / "tgt.obj", inputs / "m.yml"
    corr = inputs / "corr" / "correspondence.npz"
    if kind == "missing-source":
        return ["correspond", tmp / "bad.obj", tgt, markers]
    if kind == "bad-line-in-target":
        return ["correspond", src, put(tmp / "bad.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n"),
                markers]
    if kind == "zero-area-source":
        flat = put(tmp / "flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 0 0\nf 1 2 3\nf 2 3 4\n")
        return ["correspond", flat, tgt, put(tmp / "m.txt", "0 0\n")]
    if kind == "marker-yaml":
        return ["correspond", src, tgt, put(tmp / "m.yml", "markers: ['0:0', '1:1'\n")]
    if kind == "marker-out-of-range":
        return ["correspond", src, tgt, put(tmp / "m.yml", "markers: ['0:0', '1:1', '900:2']\n")]
    if kind == "second-pose-of-another-mesh":
        # p1 comes first and is fine: its result must not be written (nor replace p1.obj).
        return ["transfer", "--poses", inputs / "p1.obj",
                write_obj_text(tmp / "fewer.obj", *icosphere(1)), "--correspondence", corr]
    if kind == "truncated-correspondence":
        data = corr.read_bytes()
        return ["transfer", "--poses", inputs / "p1.obj", "--correspondence",
                put(tmp / "truncated.npz", data[: len(data) // 2])]
    if kind == "stale-correspondence":
        return ["transfer", "--poses", inputs / "p1.obj", "--correspondence",
                stale_correspondence(inputs, tmp / "correspondence.npz")]
    if kind == "config-setting":
        for name in ("src.obj", "tgt.obj", "p1.obj", "m.yml"):
            shutil.copy(inputs / name, tmp / name)
        return ["run", put(tmp / "job.yml", "source: {reference: src.obj, poses: [p1.obj]}\n"
                           "target: {reference: tgt.obj}\nmarkers: m.yml\n"
                           "settings: {w_smoth: 2}\n")]
    raise AssertionError(kind)


CLI_FAILURES = [
    ("missing-source", r"bad\.obj: no such mesh file; check the path"),
    ("bad-line-in-target", r"bad\.obj: line 4: vertex index 4 is out of range \(the file has 3 "
     r"vertex records; OBJ indices start at 1\)"),
    ("zero-area-source", r"flat\.obj: every triangle has zero area"),
    ("marker-yaml", r"m\.yml: not valid YAML \(line 2\)"),
    ("marker-out-of-range", r"m\.yml: markers\[2\]: source vertex 900 is out of range \(the "
     r"source mesh has 162 vertices; indices are 0-based\)"),
    ("second-pose-of-another-mesh", r"fewer\.obj: has 42 vertices, the source reference "
     r"\(src\.obj\) has 162; a pose must be the reference mesh re-posed"),
    ("truncated-correspondence", r"truncated\.npz: not a readable correspondence file .*; it "
     r"may be truncated: run deftransfer correspond again"),
    ("stale-correspondence", r"tgt\.obj: the target changed since correspondence\.npz was "
     r"made; run deftransfer correspond again"),
    ("config-setting", r"job\.yml: settings: unknown setting 'w_smoth'"),
]


@pytest.mark.parametrize(("kind", "match"), CLI_FAILURES, ids=[k for k, _ in CLI_FAILURES])
def test_a_user_error_is_one_line_exit_2_and_writes_nothing(inputs, earlier, tmp_path, capsys,
                                                            kind, match):
    assert_fails_cleanly(failing_run(inputs, tmp_path, kind), match, capsys, tmp_path, earlier)


def test_a_user_error_that_changes_the_folder_is_caught_and_the_folder_put_back(
        inputs, earlier, tmp_path, capsys, monkeypatch):
    """The shared earlier folder is only safe to share if a run that wrongly writes into
    it fails the test and is undone."""
    import deftransfer.cli

    before = snapshot(earlier)

    def writes_then_fails(argv):
        if argv[argv.index("--out") + 1] == str(earlier):
            (earlier / "p1.obj").write_text("half-written\n")
        sys.stderr.write("deftransfer: error: m.yml: simulated\n")
        return 2

    monkeypatch.setattr(deftransfer.cli, "main", writes_then_fails)
    with pytest.raises(AssertionError):
        assert_fails_cleanly(["correspond"], r"m\.yml: simulated", capsys, tmp_path, earlier)
    assert snapshot(earlier) == before


def test_an_unreadable_mesh_is_one_line_naming_the_permission(inputs, earlier, tmp_path, capsys):
    bad = put(tmp_path / "locked.obj", (inputs / "src.obj").read_text())
    bad.chmod(0)
    try:
        if os.access(bad, os.R_OK):
            pytest.skip("running as root: chmod 000 does not stop reading (see a-folder)")
        match = r"locked\.obj: cannot read \(Permission denied\); check the file's permissions"
        with pytest.raises(MeshError, match=match):
            read_obj(bad)
        assert_fails_cleanly(["correspond", bad, inputs / "tgt.obj", inputs / "m.yml"], match,
                             capsys, tmp_path, earlier)
    finally:
        bad.chmod(0o644)


def test_transfer_without_a_correspondence_says_to_run_correspond_first(inputs, tmp_path, capsys):
    out = tmp_path / "empty-out"
    code, stdout, err = run_cli(["transfer", "--poses", inputs / "p1.obj", "--out", out, "-q"],
                                capsys)
    assert_one_line_error(code, stdout, err, r"empty-out/correspondence\.npz: no correspondence "
                          r"file; run deftransfer correspond first")
    assert not out.exists()



"""The command line (deftransfer.cli): its arguments parsed into options (paths from the
working folder, a settings file under the flags, the parameters a library error names
given as their flags), exit codes and one-line errors, --debug, --help and --version
without NumPy, and the streams' error handler; what a command does is its own file's
(tests/test_commands_<command>.py)."""

import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import (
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


def test_a_bad_pair_weight_is_one_line(job, tmp_path, capsys):
    (job / "bad.yml").write_text("settings:\n  pair_weight: volume\n")
    code, _, err = run_cli(["correspond", str(job / "src.obj"), str(job / "tgt.obj"),
                        str(job / "markers.yml"), "--out", str(tmp_path / "out"), "--settings",
                        str(job / "bad.yml")], capsys)
    assert code == 2 and "setting pair_weight: expected 'count' or 'area', found 'volume'" in err
    with pytest.raises(SystemExit) as exc:
        main(["transfer", "--poses", str(job / "poses" / "p1.obj"), "--pair-weight", "volume"])
    assert exc.value.code == 2 and "invalid choice: 'volume'" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["--version"], ["--help"], ["correspond", "--help"],
                                  ["transfer", "--help"]])
def test_version_and_help_import_no_numpy_scipy_or_plotly(argv, tmp_path):
    # They answer at once: NumPy and SciPy are imported by what computes, plotly by what
    # draws pages (docs/benchmarks.md, "Start-up").
    modules = imported_by_cli(argv, tmp_path / "modules.txt")
    assert "deftransfer.cli" in modules
    assert not {"numpy", "scipy", "plotly"} & modules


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


# --------------------------------------------------------------------------------------
# Consoles


def test_main_restores_the_streams_error_handler(capsys):
    before = (sys.stdout.errors, sys.stderr.errors)
    assert main(["view", "/nonexistent-folder → here"]) == 2
    assert (sys.stdout.errors, sys.stderr.errors) == before
    assert "→ here" in capsys.readouterr().err  # a UTF-8 stream writes it as it is

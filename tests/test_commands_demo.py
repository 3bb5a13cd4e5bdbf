"""deftransfer demo (deftransfer.commands.demo): the bundled walk from any folder, after a
plain install too, and a failing write into its folder."""

from __future__ import annotations

import errno
import subprocess

import pytest
from faults import Failing, assert_write_error, seam
from helpers import run_cli


def test_demo_runs_from_any_folder_and_view_finds_it(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, stdout, err = run_cli(["demo", "--out", "d", "-q", "--no-html"], capsys)
    assert code == 0, err
    assert len(list((tmp_path / "d").glob("walk_*.obj"))) == 16
    code, _, err = run_cli(["view", "d"], capsys)
    assert code == 2 and "no results page here" in err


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


def test_a_failing_write_is_one_line_and_leaves_no_folder(tmp_path, capsys, monkeypatch):
    """The demo (a run of its config): a write that fails is one line (tests/faults.py),
    and the folder it would have made is not there."""
    with seam(monkeypatch, Failing("write", 2, errno.EDQUOT)):
        assert_write_error(*run_cli(["demo", "--out", tmp_path / "demo", "-q"], capsys),
                           errno.EDQUOT, tmp_path / "demo")
    assert not (tmp_path / "demo").exists()

"""deftransfer run as a library call: a config whose files do not fit is refused before
anything is written."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, icosphere, put, run_cli, snapshot, write_obj_text

from deftransfer.commands import run_config
from deftransfer.errors import (
    ConfigError,
    MarkerError,
    MeshError,
    PoseError,
)
from deftransfer.io import read_obj
from deftransfer.settings import Given


def job_with(inputs, folder, config: str):
    for name in ("src.obj", "tgt.obj", "p1.obj", "m.yml"):
        shutil.copy(inputs / name, folder / name)
    write_obj_text(folder / "src2.obj", *icosphere(1))
    return put(folder / "job.yml", config)


JOB = ("source: {reference: src.obj, poses: [p1.obj]}\ntarget: {reference: tgt.obj}\n"
       "markers: m.yml\n")


@pytest.mark.parametrize(("config", "error", "match"), [
    pytest.param(JOB.replace("src.obj,", "nope.obj,"), MeshError,
                 r"nope\.obj: no such mesh file", id="no-mesh"),
    pytest.param(JOB.replace("[p1.obj]", "[p1.obj, gone.obj]"), MeshError,
                 r"gone\.obj: no such mesh file", id="no-pose"),  # every pose read first
    pytest.param(JOB.replace("[p1.obj]", "[p1.obj, src2.obj]"), PoseError,
                 r"src2\.obj: has 42 vertices, the source reference \(src\.obj\) has 162",
                 id="bad-pose"),
    pytest.param(JOB.replace("markers: m.yml", "markers: ['0:0', '1:999']"), MarkerError,
                 r"job\.yml: markers\[1\]: target vertex 999 is out of range \(the target mesh "
                 r"has 162 vertices; indices are 0-based\)", id="marker-out-of-range"),
    pytest.param(JOB + "settings: {w_smoth: 2}\n", ConfigError,
                 r"job\.yml: settings: unknown setting 'w_smoth'", id="unknown-setting"),
])
def test_a_config_whose_files_do_not_fit_is_refused_before_anything_is_written(
        inputs, tmp_path, config, error, match):
    with pytest.raises(error, match=match):
        run_config(job_with(inputs, tmp_path, config), out_dir=tmp_path / "o",
                   given=Given(output={"html": False}))
    assert not (tmp_path / "o").exists()


def test_outputs_are_deterministic(inputs, tmp_path, capsys):
    """Same inputs, byte-identical OBJ and npz: twice in this process and once in another
    (another hash seed)."""
    def job(out: Path) -> list:
        return ["run", inputs / "job.yml", "--out", out, "--no-html", "-q"]

    for name in ("a", "b"):
        assert run_cli(job(tmp_path / name), capsys)[0] == 0
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    subprocess.run([sys.executable, "-m", "deftransfer", *map(str, job(tmp_path / "c"))],
                   check=True, env=env, cwd=ROOT, capture_output=True)
    runs = [snapshot(tmp_path / name) for name in ("a", "b", "c")]
    assert sorted(runs[0]) == ["correspondence.npz", "p1.obj", "p2.obj"]
    assert runs[0] == runs[1] == runs[2]


def test_run_writes_the_correspondence_and_every_pose(job, tmp_path, capsys):
    code, stdout, err = run_cli(["run", str(job / "job.yml"), "--out", str(tmp_path / "o"),
                                 "--no-html", "-q"], capsys)
    assert code == 0, err
    assert "done in" in stdout
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["correspondence.npz",
                                                                   "p1.obj", "p2.obj"]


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

"""deftransfer run as a library call: a config whose files do not fit is refused before
anything is written."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import ROOT, icosphere, put, run_cli, snapshot, write_obj_text

from deftransfer.commands import run_config
from deftransfer.errors import (
    ConfigError,
    MarkerError,
    MeshError,
    PoseError,
)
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

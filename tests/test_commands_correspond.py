"""deftransfer correspond as a library call: what it checks before writing, and that a
refusal writes nothing."""

import time

import numpy as np
import pytest
from helpers import icosphere, imported_by_cli, put, run_cli, write_obj_text

from deftransfer import diagnostics
from deftransfer.commands import run_correspond
from deftransfer.errors import (
    MarkerError,
)
from deftransfer.io import read_obj
from deftransfer.similarity import axis_rotation


def test_the_checks_time_counts_the_marker_checks_before_the_correspondence(
        tmp_path, monkeypatch):
    V, F = icosphere(2)
    source = write_obj_text(tmp_path / "s.obj", V, F)
    target = write_obj_text(tmp_path / "t.obj", V * [1.2, 0.9, 0.8], F)
    real = diagnostics.marker_findings

    def slow(**kwargs):
        time.sleep(0.3)
        return real(**kwargs)

    monkeypatch.setattr(diagnostics, "marker_findings", slow)
    report, _ = run_correspond(source, target, np.stack([np.arange(12)] * 2, axis=1),
                               out_dir=tmp_path / "out", html=False)
    assert report.timings["checks"] >= 0.3
    assert set(report.timings) >= {"load", "checks", "correspondence", "deformation", "matching"}
    assert [p.name for p in report.files] == ["correspondence.npz"]


@pytest.mark.parametrize(("name", "content", "match"), [
    pytest.param("m.yml", "markers: ['0:0', '1:1', '900:2']\n",
                 r"m\.yml: markers\[2\]: source vertex 900 is out of range \(the source mesh has "
                 r"162 vertices; indices are 0-based\)", id="source"),
    pytest.param("m.yml", "markers: ['0:0', '1:162']\n",
                 r"m\.yml: markers\[1\]: target vertex 162 is out of range \(the target mesh has "
                 r"162 vertices; indices are 0-based\)", id="target"),
    pytest.param("m.txt", "0 0\n1 1\n2 5000\n",
                 r"m\.txt: markers\[2\]: target vertex 5000 is out of range", id="txt"),
    pytest.param("m.cons", "2\n0, 0\n999, 1\n",
                 r"m\.cons: markers\[1\]: source vertex 999 is out of range", id="cons"),
])
def test_an_out_of_range_marker_names_its_file_and_entry_and_writes_nothing(
        inputs, tmp_path, name, content, match):
    with pytest.raises(MarkerError, match=match):
        run_correspond(inputs / "src.obj", inputs / "tgt.obj", put(tmp_path / name, content),
                       out_dir=tmp_path / "o", html=False)
    assert not (tmp_path / "o").exists()


def test_correspond_without_pages_imports_no_plotly_nor_other_formats(job, tmp_path):
    out = tmp_path / "out"
    modules = imported_by_cli(["correspond", job / "src.obj", job / "tgt.obj",
                               job / "markers.yml", "--out", out, "--no-html", "-q"],
                              tmp_path / "modules.txt")
    assert (out / "correspondence.npz").is_file()
    assert "deftransfer.correspondence" in modules
    assert not {"plotly", "deftransfer.web.pages", "deftransfer.web.figures"} & modules
    # the registry imports a format where it is read or written: OBJ in, npz out
    assert "deftransfer.io.obj" in modules
    assert not {"deftransfer.io.gltf", "deftransfer.io.usd", "deftransfer.io.fbx",
                "deftransfer.io.pointcache"} & modules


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

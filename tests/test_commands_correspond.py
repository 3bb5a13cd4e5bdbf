"""deftransfer correspond as a library call: what it checks before writing, and that a
refusal writes nothing."""

import time

import numpy as np
import pytest
from helpers import icosphere, imported_by_cli, put, write_obj_text

from deftransfer import diagnostics
from deftransfer.commands import run_correspond
from deftransfer.errors import (
    MarkerError,
)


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

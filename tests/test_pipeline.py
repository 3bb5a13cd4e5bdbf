import time

import numpy as np
from conftest import icosphere, write_obj_text

from deftransfer import diagnostics
from deftransfer.pipeline import run_correspond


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

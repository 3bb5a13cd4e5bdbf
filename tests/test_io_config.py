import numpy as np
import pytest

from deftransfer.errors import ConfigError
from deftransfer.io import read_config


def test_config_paths_relative_to_config(tmp_path):
    sub = tmp_path / "cfg"
    sub.mkdir()
    (sub / "c.yml").write_text(
        "source:\n  reference: ../a/src.obj\n  poses: [../a/p1.obj, ../a/p2.obj]\n"
        "  pose_scale: 2\ntarget:\n  reference: ../a/tgt.obj\nmarkers: ['0:1']\n"
        "settings:\n  w_identity: 0.01\n"
    )
    cfg = read_config(sub / "c.yml")
    assert cfg.source_reference == tmp_path / "a" / "src.obj"
    assert [p.name for p in cfg.source_poses] == ["p1.obj", "p2.obj"]
    assert cfg.pose_scale == 2.0 and cfg.settings == {"w_identity": 0.01}
    (sub / "m.txt").write_text("0 1\n")
    (sub / "d.yml").write_text("source: {reference: s.obj}\ntarget: {reference: t.obj}\n"
                               "markers: m.txt\n")
    np.testing.assert_array_equal(read_config(sub / "d.yml").markers, [[0, 1]])
    (sub / "e.yml").write_text("source: {reference: s.obj}\nmarkers: ['0:1']\n")
    with pytest.raises(ConfigError, match="needs a 'target:' mapping"):
        read_config(sub / "e.yml")

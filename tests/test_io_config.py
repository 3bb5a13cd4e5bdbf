import numpy as np
import pytest

from deftransfer.errors import ConfigError
from deftransfer.io import read_config
from deftransfer.settings import STILL_TOLERANCE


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


def test_constraints_section(tmp_path):
    head = "source: {reference: s.obj}\ntarget: {reference: t.obj}\nmarkers: ['0:1']\n"
    (tmp_path / "c.yml").write_text(head + "constraints:\n  follow: ['3:4', [5, 6]]\n"
                                    "  fixed: [7, 8]\n  still: true\n")
    c = read_config(tmp_path / "c.yml").constraints
    np.testing.assert_array_equal(c.follow, [[3, 4], [5, 6]])
    np.testing.assert_array_equal(c.fixed, [7, 8])
    assert c.still == STILL_TOLERANCE
    (tmp_path / "d.yml").write_text(head + "constraints: {still: 0.001}\n")
    assert read_config(tmp_path / "d.yml").constraints.still == 0.001
    (tmp_path / "e.yml").write_text(head)
    assert not read_config(tmp_path / "e.yml").constraints


@pytest.mark.parametrize(
    "section, match",
    [
        ("constraints: [1, 2]", r"constraints: expected a mapping with follow:, fixed: or still:"),
        ("constraints: {fix: [1]}", r"constraints: unknown key 'fix' \(known: fixed, follow, "),
        ("constraints: {fixed: [1.5]}", r"constraints\.fixed\[0\]: 1\.5 is not a vertex index"),
        ("constraints: {follow: ['1-2']}", r"constraints\.follow\[0\]"),
        ("constraints: {still: maybe}", r"constraints: constraints still: expected true, false"),
    ],
)
def test_bad_constraints_section(tmp_path, section, match):
    (tmp_path / "c.yml").write_text(
        "source: {reference: s.obj}\ntarget: {reference: t.obj}\nmarkers: ['0:1']\n" + section
    )
    with pytest.raises(ConfigError, match=match):
        read_config(tmp_path / "c.yml")

import numpy as np
import pytest
from fuzzing import FUZZ, MARKERS_TXT, mutated, only_own_errors, write
from helpers import ROOT, put
from hypothesis import given
from hypothesis import strategies as st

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
        ("constraints: {fix: [1]}",
         r"constraints: unknown key 'fix' \(known: contacts, fixed, follow, "),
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


def test_pose_globs_expand_in_natural_order(tmp_path):
    job = tmp_path / "job [take 1]"  # glob characters in the config's folder stay literal
    (job / "anim").mkdir(parents=True)
    for k in (10, 2, 1):
        (job / "anim" / f"walk_{k}.obj").write_text("")
    (job / "anim" / "notes.txt").write_text("")
    (job / "c.yml").write_text(
        "source:\n  reference: s.obj\n  poses: [anim/walk_*.obj, extra.obj]\n"
        "target:\n  reference: t.obj\nmarkers: ['0:1']\n")
    cfg = read_config(job / "c.yml")
    assert [p.name for p in cfg.source_poses] == ["walk_1.obj", "walk_2.obj", "walk_10.obj",
                                                  "extra.obj"]
    assert cfg.source_poses[0] == job / "anim" / "walk_1.obj"


def test_a_glob_that_matches_nothing_is_an_error(tmp_path):
    (tmp_path / "c.yml").write_text("source:\n  reference: s.obj\n  poses: [anim/*.obj]\n"
                                    "target:\n  reference: t.obj\nmarkers: ['0:1']\n")
    with pytest.raises(ConfigError, match=r"c\.yml: source\.poses\[0\]: 'anim/\*\.obj' matches "
                                          r"no file \(looked in .*\); check the pattern"):
        read_config(tmp_path / "c.yml")


@pytest.mark.parametrize(("text", "match"), [
    ("setting:\n  w_identity: 0.1\n",
     r"c\.yml: unknown key 'setting'; the keys are source, target, markers, settings, "
     r"constraints, output"),
    ("source:\n  reference: s.obj\n  pose: [a.obj]\n",
     r"c\.yml: source: unknown key 'pose'; the keys are reference, object, poses, pose_scale"),
])
def test_unknown_config_keys_are_refused_with_the_known_ones(tmp_path, text, match):
    base = {"source": "source:\n  reference: s.obj\n", "target": "target:\n  reference: t.obj\n",
            "markers": "markers: ['0:1']\n"}
    if text.startswith("source"):
        base.pop("source")
    (tmp_path / "c.yml").write_text("".join(base.values()) + text)
    with pytest.raises(ConfigError, match=match):
        read_config(tmp_path / "c.yml")


GOOD = "source: {reference: s.obj}\ntarget: {reference: t.obj}\nmarkers: ['0:1']\n"
BAD_CONFIGS = [
    pytest.param(None, r"job\.yml: no such YAML file", id="missing"),
    pytest.param("source: [a\n", r"job\.yml: not valid YAML", id="invalid-yaml"),
    pytest.param("- a\n- b\n", r"job\.yml: expected a YAML mapping at the top level, found list",
                 id="not-a-mapping"),
    pytest.param("source: {reference: s.obj}\nmarkers: ['0:1']\n",
                 r"job\.yml: needs a 'target:' mapping", id="no-target"),
    pytest.param(GOOD.replace("s.obj}", "s.obj, pose_scale: -1}"),
                 r"job\.yml: source\.pose_scale: expected a positive number or 'auto', found -1",
                 id="negative-pose-scale"),
    pytest.param(GOOD.replace("s.obj}", "s.obj, pose_scale: .inf}"),  # accepted once
                 r"job\.yml: source\.pose_scale: expected a positive number or 'auto', found inf",
                 id="infinite-pose-scale"),
    # Paths that escaped as RuntimeError or ValueError once.
    pytest.param(GOOD.replace("s.obj", "'~nosuchuser/s.obj'"),
                 r"job\.yml: source\.reference: '~nosuchuser/s\.obj' is not a usable path",
                 id="unknown-home"),
    pytest.param(GOOD.replace("s.obj", '"s\\0.obj"'),
                 r"job\.yml: source\.reference: 's\\x00\.obj' is not a usable path",
                 id="nul-in-path"),
]


@pytest.mark.parametrize(("content", "match"), BAD_CONFIGS)
def test_a_bad_config_is_refused_naming_the_file_and_key(tmp_path, content, match):
    with pytest.raises(ConfigError, match=match):
        read_config(put(tmp_path / "job.yml", content))


# Fed mutated configs, the reader raises the project's own errors only (hypothesis)
CONFIG_YML = (
    "source:\n  reference: src.obj\n  poses: [p1.obj, p2.obj]\n  pose_scale: auto\n"
    "target:\n  reference: tgt.obj\n  poses: []\n"
    "markers: ['0:1', '2:3']\nsettings:\n  w_identity: 0.01\n"
)
CONFIG_WITH_FILE_YML = (
    'source: {reference: "src.obj", poses: "p1.obj"}\ntarget: {reference: tgt.obj}\n'
    "markers: m.txt\n"
)


@FUZZ
@given(seed=st.sampled_from([CONFIG_YML, CONFIG_WITH_FILE_YML]), data=st.data())
def test_config_reader_fuzz(tmp_path, seed, data):
    write(tmp_path, "m.txt", MARKERS_TXT)
    only_own_errors(read_config, write(tmp_path, "job.yml", data.draw(mutated(seed.encode()))))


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

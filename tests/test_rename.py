"""--rename (deftransfer.rename, deftransfer.io.read_rename): shape names between the
ICT / Audio2Face and ARKit conventions, or a user's mapping, through every output."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import bend, run_cli, write_obj_text

from deftransfer.errors import ConfigError
from deftransfer.io import glb_poses, npz_poses, read_obj, read_rename
from deftransfer.rename import renamed_shapes

ICT = ("eyeBlink_L", "eyeBlink_R", "jawOpen", "mouthSmile_R")
ARKIT = ("eyeBlinkLeft", "eyeBlinkRight", "jawOpen", "mouthSmileRight")


def test_the_conventions_convert_both_ways_and_round_trip():
    assert renamed_shapes(ICT, "arkit") == ARKIT
    assert renamed_shapes(ARKIT, "ict") == ICT
    assert renamed_shapes(renamed_shapes(ICT, "arkit"), "ict") == ICT


@pytest.mark.parametrize("names, rename, match", [
    (ICT, {"eyeBlink_L": "jawOpen"}, "shapes 'eyeBlink_L' and 'jawOpen' would both be named "
     "'jawOpen'; give each a name of its own"),
    (ICT, {"blink": "eyeBlinkLeft"}, r"no shape is named 'blink' \(the shapes: eyeBlink_L, "),
    (("eyeBlink_L", "eyeBlinkLeft"), "arkit", "would both be named 'eyeBlinkLeft'"),
    (ICT, "facs", "expected arkit or ict or a YAML file"),
])
def test_a_mapping_that_merges_two_shapes_or_names_a_missing_one_is_refused(names, rename, match):
    with pytest.raises(ConfigError, match=match):
        renamed_shapes(names, rename)


def test_a_rename_file_is_a_mapping_of_names(tmp_path):
    good = tmp_path / "rename.yml"
    good.write_text("eyeBlink_L: blinkLeft\njawOpen: open\n")
    assert read_rename(good) == {"eyeBlink_L": "blinkLeft", "jawOpen": "open"}
    bad = tmp_path / "bad.yml"
    bad.write_text("eyeBlink_L: [a, b]\n")
    with pytest.raises(ConfigError, match=r"bad.yml: entry 'eyeBlink_L': expected 'old name: "
                       "new name'"):
        read_rename(bad)


@pytest.fixture
def shapes(job, tmp_path):
    source = read_obj(job / "src.obj")
    folder = tmp_path / "shapes"
    folder.mkdir()
    for i, name in enumerate(ICT):
        write_obj_text(folder / f"{name}.obj", bend(source.V, 0.2 * (i + 1)), source.F)
    return [folder / f"{name}.obj" for name in ICT]


def test_names_and_order_survive_the_rename_into_every_output(job, shapes, tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = run_cli(["correspond", str(job / "src.obj"), str(job / "tgt.obj"),
                            str(job / "markers.yml"), "--out", str(out), "--no-html", "-q"],
                           capsys)
    assert code == 0, err
    code, _, err = run_cli(["transfer", "--poses", *map(str, shapes), "--out", str(out),
                            "--no-html", "-q", "--shapes", "--rename", "arkit",
                            "--format", "obj,glb,npz"], capsys)
    assert code == 0, err
    target = read_obj(job / "tgt.obj")
    assert list(glb_poses(out / "tgt.glb", target)[0]) == list(ARKIT)
    names, poses = npz_poses(out / "tgt.npz", target)
    assert list(names) == list(ARKIT)
    for k, name in enumerate(ARKIT):
        np.testing.assert_allclose(read_obj(out / f"{name}.obj").V, poses[k], atol=1e-6)
    # A file of the user's own: the names it gives, the others kept, the order kept.
    mine = tmp_path / "mine.yml"
    mine.write_text("eyeBlink_R: blink_right\nmouthSmile_R: smile\n")
    code, _, err = run_cli(["transfer", "--poses", *map(str, shapes), "--out",
                            str(tmp_path / "mine"), "--correspondence",
                            str(out / "correspondence.npz"), "--no-html", "-q", "--shapes",
                            "--rename", str(mine), "--format", "npz"], capsys)
    assert code == 0, err
    assert list(npz_poses(tmp_path / "mine" / "tgt.npz", target)[0]) == [
        "eyeBlink_L", "blink_right", "jawOpen", "smile"]


def test_a_bad_rename_file_is_a_one_line_error_and_writes_nothing(job, shapes, tmp_path, capsys):
    out = tmp_path / "out"
    run_cli(["correspond", str(job / "src.obj"), str(job / "tgt.obj"), str(job / "markers.yml"),
             "--out", str(out), "--no-html", "-q"], capsys)
    before = sorted(p.name for p in out.iterdir())
    merge = tmp_path / "merge.yml"
    merge.write_text("eyeBlink_L: blink\neyeBlink_R: blink\n")
    code, stdout, err = run_cli(["transfer", "--poses", *map(str, shapes), "--out", str(out),
                                 "--no-html", "-q", "--shapes", "--rename", str(merge),
                                 "--format", "obj,glb"], capsys)
    assert code != 0
    assert err.strip().count("\n") == 0
    assert "merge.yml: shapes 'eyeBlink_L' and 'eyeBlink_R' would both be named 'blink'" in err
    assert sorted(p.name for p in out.iterdir()) == before

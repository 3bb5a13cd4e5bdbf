"""--format, --fps, --shapes and pose files holding several poses, end to end."""

import json
import struct

import numpy as np
import pytest
from helpers import run_cli, write_obj_text

from deftransfer.io import (
    PoseSet,
    glb_bytes,
    glb_poses,
    mdd_bytes,
    mdd_poses,
    npz_pose_bytes,
    npz_poses,
    pc2_bytes,
    pc2_poses,
    read_obj,
)


def glb_times(path) -> list[float]:
    """The times of a glb's pose animation (its sampler input's bounds: first, last)."""
    data = path.read_bytes()
    doc = json.loads(data[20 : 20 + struct.unpack_from("<I", data, 12)[0]])
    accessor = doc["accessors"][doc["animations"][0]["samplers"][0]["input"]]
    return [accessor["min"][0], accessor["max"][0]]


def mdd_times(path) -> np.ndarray:
    frames = struct.unpack_from(">i", path.read_bytes())[0]
    return np.frombuffer(path.read_bytes(), ">f4", frames, 8)


READERS = {"glb": glb_poses, "pc2": pc2_poses, "mdd": mdd_poses, "npz": npz_poses}
WRITERS = {"glb": glb_bytes, "pc2": pc2_bytes, "mdd": mdd_bytes, "npz": npz_pose_bytes}


@pytest.fixture
def corresponded(job, tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = run_cli(["correspond", str(job / "src.obj"), str(job / "tgt.obj"),
                        str(job / "markers.yml"), "--out", str(out), "--no-html", "-q"], capsys)
    assert code == 0, err
    return out


def test_every_format_reads_back_as_the_obj_results(job, corresponded, capsys):
    out = corresponded
    code, stdout, err = run_cli(["transfer", "--poses", str(job / "poses" / "p1.obj"),
                             str(job / "poses" / "p2.obj"), "--out", str(out), "--no-html", "-q",
                             "--format", "glb,pc2", "--format", "mdd", "--format", "npz,obj",
                             "--fps", "12"], capsys)
    assert code == 0, err
    target = read_obj(job / "tgt.obj")
    obj = np.stack([read_obj(out / f"{p}.obj").V for p in ("p1", "p2")])
    for fmt, read in READERS.items():
        names, V = read(out / f"tgt.{fmt}", target)
        expected = ["p1", "p2"] if fmt in ("glb", "npz") else ["tgt-0001", "tgt-0002"]
        assert names == expected, fmt
        # float32 formats: within float32 rounding of the coordinates (|x| < 2)
        np.testing.assert_allclose(V, obj, rtol=0, atol=2e-6 if fmt != "npz" else 1e-8)
    # --fps: the glb's animation and the MDD's frame times (PC2 has frames, no times).
    np.testing.assert_allclose(glb_times(out / "tgt.glb"), [0, 1 / 12], rtol=1e-6)
    np.testing.assert_allclose(mdd_times(out / "tgt.mdd"), [0, 1 / 12], rtol=1e-6)


def test_default_is_obj_only(job, corresponded, capsys):
    code, _, err = run_cli(["transfer", "--poses", str(job / "poses" / "p1.obj"), "--out",
                        str(corresponded), "--no-html", "-q"], capsys)
    assert code == 0, err
    assert sorted(p.name for p in corresponded.iterdir()) == ["correspondence.npz", "p1.obj"]


@pytest.mark.parametrize("fmt", ["glb", "pc2", "mdd", "npz"])
def test_source_poses_from_one_file(job, corresponded, tmp_path, capsys, fmt):
    """A source animation in one glb/pc2/mdd/npz transfers as its OBJ frames do."""
    source = read_obj(job / "src.obj")
    frames = np.stack([read_obj(job / "poses" / f"p{i}.obj").V for i in (1, 2)])
    cache = tmp_path / f"walk.{fmt}"
    cache.write_bytes(WRITERS[fmt](PoseSet(mesh=source, V_poses=frames, names=("p1", "p2"))))
    code, _, err = run_cli(["transfer", "--poses", str(job / "poses" / "p1.obj"),
                        str(job / "poses" / "p2.obj"), "--out", str(corresponded), "--no-html",
                        "-q", "--format", "npz"], capsys)
    assert code == 0, err
    _, expected = npz_poses(corresponded / "tgt.npz", read_obj(job / "tgt.obj"))
    out = tmp_path / "from-cache"
    code, stdout, err = run_cli(["transfer", "--poses", str(cache), "--correspondence",
                             str(corresponded / "correspondence.npz"), "--out", str(out),
                             "--no-html", "-q", "--format", "npz"], capsys)
    assert code == 0, err
    assert "2 poses" in stdout
    names, V = npz_poses(out / "tgt.npz", read_obj(job / "tgt.obj"))
    assert names == (["p1", "p2"] if fmt in ("glb", "npz") else ["walk-0001", "walk-0002"])
    np.testing.assert_allclose(V, expected, rtol=0, atol=1e-5)


def test_unknown_format_names_the_flag(job, corresponded, capsys):
    code, stdout, err = run_cli(["transfer", "--poses", str(job / "poses" / "p1.obj"), "--out",
                             str(corresponded), "-q", "--format", "obj,fbx"], capsys)
    assert code == 2 and stdout == ""
    assert err.strip() == ("deftransfer: error: deftransfer reads, but does not write, the "
                           "format 'fbx'; choose from obj, glb, mdd, npz, pc2, usd, usda, usdc, "
                           "usdz (--format)")
    assert not (corresponded / "p1.obj").exists()


def test_pose_names_must_be_unique_across_files(job, corresponded, tmp_path, capsys):
    source = read_obj(job / "src.obj")
    cache = tmp_path / "both.npz"
    cache.write_bytes(npz_pose_bytes(PoseSet(mesh=source, V_poses=source.V[None],
                                             names=("p1",))))
    code, _, err = run_cli(["transfer", "--poses", str(job / "poses" / "p1.obj"), str(cache),
                        "--out", str(corresponded), "-q"], capsys)
    assert code == 2
    assert "both.npz: pose 'p1' has the same name as one of" in err


def test_config_output_section(job, tmp_path, capsys):
    (job / "job.yml").write_text((job / "job.yml").read_text()
                                 + "output:\n  formats: [glb, obj]\n  fps: 10\n")
    out = tmp_path / "o"
    code, _, err = run_cli(["run", str(job / "job.yml"), "--out", str(out), "--no-html", "-q"],
                       capsys)
    assert code == 0, err
    assert {"tgt.glb", "p1.obj", "p2.obj"} <= {p.name for p in out.iterdir()}
    np.testing.assert_allclose(glb_times(out / "tgt.glb"), [0, 1 / 10], rtol=1e-6)  # fps: 10
    code, _, err = run_cli(["run", str(job / "job.yml"), "--out", str(tmp_path / "o2"),
                        "--no-html", "-q", "--format", "pc2"], capsys)
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "o2").iterdir()) == ["correspondence.npz",
                                                                    "tgt.pc2"]


def _one_sided_shape(job, tmp_path):
    """A blendshape that moves the top of the source sphere only (y > 0.3)."""
    source = read_obj(job / "src.obj")
    V = source.V.copy()
    V[V[:, 1] > 0.3] += [0.0, 0.15, 0.05]
    write_obj_text(tmp_path / "raise.obj", V, source.F)
    return tmp_path / "raise.obj"


@pytest.mark.parametrize("flags, still", [([], True), (["--no-still"], False)])
def test_shapes_turn_still_on_and_write_no_animation(job, corresponded, tmp_path, capsys,
                                                     flags, still):
    shape = _one_sided_shape(job, tmp_path)
    code, stdout, err = run_cli(["transfer", "--poses", str(shape), "--out", str(corresponded),
                             "-q", "--shapes", *flags], capsys)
    assert code == 0, err
    target = read_obj(job / "tgt.obj")
    # OBJ results are exact to their printed precision (9 significant digits).
    at_rest = (np.abs(read_obj(corresponded / "raise.obj").V - target.V) < 1e-8).all(axis=1)
    # With still, the bottom of the target stays at rest; without, nothing but the
    # pinned vertex does.
    assert (at_rest.mean() > 0.3) if still else (at_rest.mean() < 0.05), at_rest.mean()
    assert not (corresponded / "animation.html").exists()
    assert (corresponded / "raise.html").exists()
    assert "animation.html" not in (corresponded / "index.html").read_text()


def test_config_shapes_turn_still_on_unless_the_config_says_false(job, tmp_path, capsys):
    shape = _one_sided_shape(job, tmp_path)
    base = (f"source:\n  reference: src.obj\n  poses: [{shape}]\n"
            "target:\n  reference: tgt.obj\nmarkers: markers.yml\noutput:\n  shapes: true\n")
    target = read_obj(job / "tgt.obj")
    for extra, still in (("", True), ("constraints:\n  still: false\n", False)):
        (job / "shapes.yml").write_text(base + extra)
        out = tmp_path / f"out-{still}"
        code, stdout, err = run_cli(["run", str(job / "shapes.yml"), "--out", str(out), "-q",
                                 "--no-html", "--format", "glb"], capsys)
        assert code == 0, err
        assert "1 file in" in stdout  # the glb alone (the correspondence is counted apart)
        _, V = glb_poses(out / "tgt.glb", target)
        at_rest = (np.abs(V[0] - target.V) < 1e-6).all(axis=1)  # float32 in a glb
        assert (at_rest.mean() > 0.3) if still else (at_rest.mean() < 0.05), at_rest.mean()


def test_no_still_contradicts_still(job, corresponded, capsys):
    code, stdout, err = run_cli(["transfer", "--poses", str(job / "poses" / "p1.obj"), "--out",
                             str(corresponded), "-q", "--still", "--no-still"], capsys)
    assert code == 2 and stdout == ""
    assert "--no-still and --still (or --still-tolerance) contradict" in err

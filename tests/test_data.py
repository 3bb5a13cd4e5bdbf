"""The paper's own meshes and results (../shared/data); skipped when absent."""

import numpy as np
import pytest
from conftest import DATA, needs_data

from deftransfer.cli import main
from deftransfer.geometry import bbox_diagonal
from deftransfer.io import read_config, read_markers, read_obj, read_obj_pose
from deftransfer.linalg import cholmod_available
from deftransfer.pipeline import run_config

pytestmark = pytest.mark.data

SUMNER = DATA / "sumner"
needs_cholmod = pytest.mark.skipif(not cholmod_available(), reason="scikit-sparse not installed")


@needs_data("sumner/markers-cat-lion.yml", "sumner/lion-poses/lion-09.obj")
@pytest.mark.parametrize("solver", ["splu", pytest.param("cholmod", marks=needs_cholmod)])
def test_cat_to_lion_matches_the_papers_lion_poses(tmp_path, solver):
    config = read_config(SUMNER / "markers-cat-lion.yml")
    _, _, comparison = run_config(SUMNER / "markers-cat-lion.yml", out_dir=tmp_path, html=False,
                                  overrides={"solver": solver})
    lion = read_obj(config.target_reference)
    diag = bbox_diagonal(lion.V)
    rms, worst = [], []
    for pose, reference in zip(config.source_poses, config.target_poses, strict=True):
        ours = read_obj(tmp_path / f"{pose.stem}.obj").V
        theirs = read_obj_pose(reference, lion)
        d = ours - theirs
        d -= d.mean(axis=0)  # the paper's results sit at an arbitrary offset
        e = np.linalg.norm(d, axis=1) / diag * 100
        rms.append(np.sqrt((e**2).mean()))
        worst.append(e.max())
    # The original implementation: 1.48 %, 6.06 % and 10.1 %.
    assert np.mean(rms) <= 1.2, rms
    assert np.mean(worst) <= 6.0, worst
    assert np.max(worst) <= 9.5, worst
    assert comparison["mean_rms_percent"] == pytest.approx(np.mean(rms))


@needs_data("sumner/markers-horse-camel.yml", "sumner/camel-poses/camel-reference.obj")
def test_horse_to_camel_runs_and_stays_finite(tmp_path, capsys):
    code = main(["run", str(SUMNER / "markers-horse-camel.yml"), "--out", str(tmp_path),
                 "--no-html", "-q"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "warning" not in captured.err  # the camel's quirks are handled silently
    camel = read_obj(SUMNER / "camel-poses" / "camel-reference.obj")
    outs = sorted(tmp_path.glob("horse-*.obj"))
    assert len(outs) == 10
    for p in outs:
        V = read_obj(p).V
        assert V.shape == camel.V.shape and np.isfinite(V).all()
        # A plausible camel: same size as the reference, not exploded.
        assert 0.7 < bbox_diagonal(V) / bbox_diagonal(camel.V) < 1.4


@needs_data("sumner/horse-camel.cons", "sumner/horse-poses/horse-reference.obj")
def test_cons_markers_of_another_implementation_fit():
    M = read_markers(SUMNER / "horse-camel.cons")
    assert M.shape == (107, 2)
    assert M[:, 0].max() < 8431 and M[:, 1].max() < 21887


@needs_data("lowpoly/markers-cat-dog.yml", "lowpoly/dog/dog_reference.obj")
def test_lowpoly_cat_to_dog_with_pose_scale(tmp_path, capsys):
    code = main(["run", str(DATA / "lowpoly" / "markers-cat-dog.yml"), "--out", str(tmp_path),
                 "--no-html", "-q"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    # The animation is 1/10 the reference's size: without a pose scale, a warning says how.
    assert "--pose-scale" in captured.err
    code = main(["run", str(DATA / "lowpoly" / "markers-cat-dog.yml"), "--out", str(tmp_path),
                 "--no-html", "-q", "--pose-scale", "auto"])
    captured = capsys.readouterr()
    assert code == 0 and "warning" not in captured.err
    dog = read_obj(DATA / "lowpoly" / "dog" / "dog_reference.obj")
    frames = sorted(tmp_path.glob("cat_*.obj"))
    assert len(frames) == 36
    sizes = [bbox_diagonal(read_obj(p).V) / bbox_diagonal(dog.V) for p in frames]
    assert 0.6 < min(sizes) and max(sizes) < 1.6
    # The dog keeps its materials and texture coordinates.
    text = frames[0].read_text()
    assert "usemtl" in text and "\nvt " in text

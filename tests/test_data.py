"""The real-data checks, end to end: the paper's cat -> lion against its own lion poses
(and in a Z-up frame), horse -> camel (and with its hooves held), the low-poly cat -> dog
at another pose scale, and the ICT face's expressions on another identity, from
../shared/data; skipped when absent. A module's own checks on these meshes are in its
file (marked ``data``: the .cons reader in test_io_markers, the rotation snap of every
same-frame pair in test_similarity, the area weighting on the horse in test_transfer)."""

import contextlib
import io
import itertools
import sys

import numpy as np
import pytest
from helpers import DATA, ROOT, needs_data

from deftransfer import Transfer, correspond
from deftransfer.cli import main
from deftransfer.commands import run_config, run_transfer
from deftransfer.geometry import bbox_diagonal
from deftransfer.io import (
    load_correspondence,
    read_config,
    read_obj,
    read_obj_pose,
)
from deftransfer.settings import Constraints, Given, OutputOptions
from deftransfer.similarity import Similarity, axis_rotation

sys.path.insert(0, str(ROOT / "scripts"))
from face_case import face_errors  # noqa: E402

pytestmark = pytest.mark.data

SUMNER = DATA / "sumner"


@needs_data("sumner/markers-cat-lion.yml", "sumner/lion-poses/lion-09.obj")
@pytest.mark.parametrize(
    "solver, rotation, bounds",
    [
        # By default the markers' rotation (1.4 deg: the two differ in proportions) is
        # snapped to none, as the two were modelled in one frame: 0.95 / 4.51 / 7.07 %.
        # The fit as it is turns every source gradient by it; the paper's own results were
        # made without, so they sit a little further: 1.02 / 4.53 / 7.16 %. Before the
        # similarity, 0.96 / 4.54 / 7.14; the original 1.48 / 6.06 / 10.1. The default
        # solver (auto) here, SuperLU with the fit: every backend gives SuperLU's result
        # (test_transfer, test_linalg), so the pair covers both without a run per backend.
        (None, None, (0.96, 4.52, 7.08)),
        ("splu", "markers", (1.03, 4.55, 7.20)),
    ],
)
def test_cat_to_lion_matches_the_papers_lion_poses(cat_lion_run, tmp_path, solver, rotation,
                                                   bounds):
    config = read_config(SUMNER / "markers-cat-lion.yml")
    if solver:
        out = tmp_path
        _, _, comparison = run_config(SUMNER / "markers-cat-lion.yml", out_dir=out,
                                      given=Given(settings={"solver": solver, "rotation": rotation},
                                                  output={"html": False}))
    else:  # the default run (conftest), whose correspondence other tests take up
        out, comparison = cat_lion_run.out, cat_lion_run.comparison
    lion = read_obj(config.target_reference)
    diag = bbox_diagonal(lion.V)
    rms, worst = [], []
    for pose, reference in zip(config.source_poses, config.target_poses, strict=True):
        ours = read_obj_pose(out / f"{pose.stem}.obj", lion)
        theirs = read_obj_pose(reference, lion)
        d = ours - theirs
        d -= d.mean(axis=0)  # the paper's results sit at an arbitrary offset
        e = np.linalg.norm(d, axis=1) / diag * 100
        rms.append(np.sqrt((e**2).mean()))
        worst.append(e.max())
    assert np.mean(rms) <= bounds[0], rms
    assert np.mean(worst) <= bounds[1], worst
    assert np.max(worst) <= bounds[2], worst
    assert comparison["mean_rms_percent"] == pytest.approx(np.mean(rms))


@pytest.fixture(scope="module")
def horse_camel(tmp_path_factory):
    """``deftransfer run`` of the horse -> camel config: exit code, folder, stderr."""
    out = tmp_path_factory.mktemp("horse-camel")
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(["run", str(SUMNER / "markers-horse-camel.yml"), "--out", str(out),
                     "--no-html", "-q"])
    return code, out, err.getvalue()


@needs_data("sumner/markers-horse-camel.yml", "sumner/camel-poses/camel-reference.obj")
def test_horse_to_camel_runs_and_stays_finite(horse_camel):
    code, out, err = horse_camel
    assert code == 0, err
    assert "warning" not in err  # the camel's quirks are handled silently
    config = read_config(SUMNER / "markers-horse-camel.yml")
    horse = read_obj(config.source_reference)
    camel = read_obj(SUMNER / "camel-poses" / "camel-reference.obj")
    outs = sorted(out.glob("horse-*.obj"))
    assert [p.stem for p in outs] == [p.stem for p in config.source_poses]
    for p, pose in zip(outs, config.source_poses, strict=True):
        V = read_obj_pose(p, camel)  # the camel's vertices and faces, else a PoseError
        assert V.shape == camel.V.shape and np.isfinite(V).all()
        # A plausible camel: same size as the reference, not exploded...
        assert 0.7 < bbox_diagonal(V) / bbox_diagonal(camel.V) < 1.4
        # ... that moves as much as the horse (RMS displacement, relative to each one's
        # size: 0.08 to 0.32 against the horse's 0.08 to 0.28), the same way on average.
        d_horse = (read_obj_pose(pose, horse) - horse.V) / bbox_diagonal(horse.V)
        d_camel = (V - camel.V) / bbox_diagonal(camel.V)
        ratio = np.sqrt((d_camel**2).sum(1).mean() / (d_horse**2).sum(1).mean())
        assert 0.9 < ratio < 1.3, (p.stem, ratio)
        assert np.linalg.norm(d_camel.mean(0) - d_horse.mean(0)) < 0.08, p.stem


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


#: One vertex under each hoof, horse -> camel (the lowest marker of each leg).
HOOVES = [[7553, 12719], [2763, 7990], [6521, 11533], [2122, 8640]]


@needs_data("sumner/markers-horse-camel.yml", "sumner/camel-poses/camel-reference.obj")
def test_camel_feet_follow_the_horses_without_sliding(horse_camel, tmp_path):
    _, corresponded, _ = horse_camel
    config = read_config(SUMNER / "markers-horse-camel.yml")
    # (One npz of the results, not ten OBJs: the results returned are what is checked.)
    rep, camel = run_transfer(config.source_poses, out_dir=tmp_path,
                              correspondence=corresponded / "correspondence.npz",
                              constraints=Constraints(follow=HOOVES),
                              output=OutputOptions(html=False, formats="npz"))
    stored = load_correspondence(corresponded / "correspondence.npz")
    horse = read_obj(config.source_reference)
    poses = np.stack([read_obj_pose(p, horse) for p in config.source_poses])
    s, t = np.array(HOOVES).T
    # Between two frames a camel hoof moves exactly as the horse's, scaled and turned.
    step_horse = stored.similarity.apply_vectors(np.diff(poses[:, s], axis=0))
    np.testing.assert_allclose(np.diff(camel[:, t], axis=0), step_horse, atol=1e-9)
    assert rep.counts["factorisations"] == 1


@needs_data("ict-face/generic_neutral_mesh.obj", "ict-face/vertex_indices.json")
def test_face_blendshapes_onto_another_identity(face_job):
    case = face_job.case
    assert face_job.corr.similarity.scale == pytest.approx(1.7, rel=0.03)
    errors = {}
    for still, weight in itertools.product((None, True), ("count", "area")):
        solver, results = face_job.transferred(still, weight)
        errors[still, weight] = face_errors(results, case)
        if still:
            for pose, result in zip(case.source_poses, results, strict=True):
                at_rest = solver.still_vertices(pose)
                assert at_rest.mean() > 0.1  # each expression holds much of the face still
                np.testing.assert_array_equal(result[at_rest], case.V_target[at_rest])
    # Measured: 14.3 % of the expressions' motion without `still`, 12.4 % with (a perfect
    # correspondence on the same topology gives 11.9 and 10.0 %: the method's own error for
    # another identity); what should stay still drifts 0.19 % / 0.027 % of the face's size.
    # With pair_weight "area" (the ICT mesh is fine around the eyes and lips, coarse on the
    # skull and neck): 12.1 % and 11.0 %, drifting 0.11 % / 0.025 % without `still`.
    for weight, bounds in (("count", (15.0, 13.0)), ("area", (12.5, 11.5))):
        assert errors[None, weight]["motion_error_percent"] < bounds[0]
        assert errors[True, weight]["motion_error_percent"] < bounds[1]
        assert errors[True, weight]["still_drift_max_percent"] < 0.03
    assert (errors[True, "count"]["still_drift_max_percent"]
            < 0.2 * errors[None, "count"]["still_drift_max_percent"])
    assert (errors[None, "area"]["still_drift_max_percent"]
            < 0.7 * errors[None, "count"]["still_drift_max_percent"])


@needs_data("sumner/markers-cat-lion.yml", "sumner/lion-poses/lion-09.obj")
def test_a_z_up_lion_gives_the_y_up_results_turned(cat_lion_run):
    """A copy of the lion turned exactly 90 deg about x, scaled and moved (a Z-up export)
    gives, by default, the Y-up run's results mapped by that similarity."""
    config = read_config(SUMNER / "markers-cat-lion.yml")
    cat, lion = read_obj(config.source_reference), read_obj(config.target_reference)
    export = Similarity(1.7, axis_rotation("x90"), [3.0, -40.0, 12.5])
    poses = np.stack([read_obj_pose(p, cat) for p in config.source_poses[:3]])
    y_up = cat_lion_run.stored  # the Y-up run's correspondence, with the default settings
    z_up = correspond(V_source=cat.V, F_source=cat.F, V_target=export.apply(lion.V),
                      F_target=lion.F, markers=config.markers)
    T_y, T_z = (Transfer(V_source=cat.V, F_source=cat.F, V_target=V_target, F_target=lion.F,
                         pairs=corr.pairs, markers=corr.markers,
                         similarity=corr.similarity).transfer_many(poses)
                for V_target, corr in ((lion.V, y_up), (export.apply(lion.V), z_up)))
    assert z_up.stats["rotation"]["choice"] == "axis-aligned"
    np.testing.assert_array_equal(z_up.pairs, y_up.pairs)
    size = bbox_diagonal(export.apply(lion.V))
    np.testing.assert_allclose(z_up.V_source_deformed, export.apply(y_up.V_source_deformed),
                               rtol=0, atol=1e-9 * size)
    np.testing.assert_allclose(T_z, export.apply(T_y), rtol=0, atol=1e-9 * size)

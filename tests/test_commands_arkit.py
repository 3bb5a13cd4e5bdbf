"""``deftransfer arkit``: the template's shapes on a head; its bad input."""

import sys

import numpy as np
import pytest
from helpers import DATA, ROOT, needs_data, run_cli

from deftransfer.arkit import ARKIT_FROM_ICT, head_misfit
from deftransfer.io.template import read_template

ICT = DATA / "ict-head"


@pytest.fixture(scope="module")
def template():
    return read_template()


def _head_markers(template, count, *, side=None):
    """``count`` landmark pairs (onto vertex k of a small target), on one ``side`` or both."""
    x = template.mesh.V[template.landmarks, 0]
    chosen = [v for v, xv in zip(template.landmarks.tolist(), x.tolist(), strict=True)
              if side is None or (xv > 0.01 if side == "left" else xv < -0.01)][:count]
    return "markers:\n" + "".join(f'  - "{v}:{k}"\n' for k, v in enumerate(chosen))


@pytest.fixture
def small_target(tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / "head.obj"
    V = rng.normal(size=(80, 3))
    path.write_text("".join(f"v {a} {b} {c}\n" for a, b, c in V)
                    + "".join(f"f {i + 1} {i + 2} {i + 3}\n" for i in range(0, 78)))
    return path


def test_too_few_markers_is_one_line_naming_the_landmarks_missing(template, small_target,
                                                                  tmp_path, capsys):
    markers = tmp_path / "few.yml"
    markers.write_text(_head_markers(template, 12))
    code, out, err = run_cli(["arkit", small_target, "--markers", markers, "--out",
                              tmp_path / "out"], capsys)
    assert code != 0 and out == ""
    assert err.count("\n") == 1
    assert "few.yml: markers: too few for the arkit template: 12 template vertices marked, " \
           "at least 20 are needed" in err
    assert "not given: " in err and "deftransfer markers --template arkit" in err
    assert not (tmp_path / "out").exists()


def test_markers_on_one_side_of_the_face_only_are_refused(template, small_target, tmp_path,
                                                         capsys):
    markers = tmp_path / "left.yml"
    markers.write_text(_head_markers(template, 30, side="left"))
    code, _, err = run_cli(["arkit", small_target, "--markers", markers, "--out",
                            tmp_path / "out"], capsys)
    assert code != 0
    assert "none on the face's right (-x); give some of: jaw line 1 of 17 (right)" in err


def test_a_cloud_does_not_fit_the_landmarks_as_a_moved_head_does(template):
    P = template.mesh.V[template.landmarks]
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    assert head_misfit(P, 3 * P @ R.T + 5) < 1e-12
    cloud = np.random.default_rng(0).normal(size=P.shape)
    from deftransfer.settings import TEMPLATE_HEAD_MISFIT
    assert head_misfit(P, cloud) > 2 * TEMPLATE_HEAD_MISFIT


@pytest.fixture(scope="module")
def ict_identity(tmp_path_factory):
    """An ICT identity (same topology) through ``arkit --names ict``: the case and results."""
    sys.path.insert(0, str(ROOT / "scripts"))
    from head_case import build_head_case, write_head_case

    from deftransfer.commands import run_arkit
    from deftransfer.io import read_mesh
    from deftransfer.io.npz import npz_poses
    from deftransfer.settings import OutputOptions, TemplateOptions

    case = build_head_case(ICT, same_topology=True)
    d = tmp_path_factory.mktemp("ict-identity")
    write_head_case(case, d)
    from deftransfer.errors import caught_warnings

    with caught_warnings() as seen:  # the parts' notes (the eyes, teeth, lashes: no markers)
        rep_c, rep_t = run_arkit(d / "target.obj", d / "markers.yml", out_dir=d / "out",
                                 template=TemplateOptions(names="ict"),
                                 output=OutputOptions(formats=("npz",), html=False))
    assert not any("look like a head" in w for w in seen)
    target = read_mesh(d / "target.obj")
    names, frames = npz_poses(d / "out" / "target.npz", target)
    return case, dict(zip(names, np.asarray(frames), strict=True)), rep_t


@pytest.mark.data
@needs_data("ict-head/generic_neutral_mesh.obj", "ict-head/vertex_indices.json")
def test_an_ict_identity_gets_every_template_shape_close_to_its_truth(ict_identity):
    case, results, report = ict_identity
    assert set(results) == set(read_template().offsets)
    assert report.counts["missing"][-1] == "tongueOut"
    diag = np.linalg.norm(np.ptp(case.V_target, axis=0))
    for p, name in enumerate(case.names[:12]):
        got, truth = results[name], case.truth[p]
        assert np.isfinite(got).all()
        motion = np.linalg.norm(truth - case.V_target, axis=1)
        error = np.linalg.norm(got - truth, axis=1)
        # Within a fifth of the shape's own motion (RMS), and still where the truth is.
        assert np.sqrt((error ** 2).mean()) < 0.2 * np.sqrt((motion ** 2).mean()), name
        still = motion <= 1e-9 * diag
        assert np.percentile(error[still], 95) < 1e-3 * diag, name


def test_every_arkit_shape_the_template_can_make_is_made(template):
    from deftransfer.arkit import arkit_shapes

    s = arkit_shapes(template.offsets, derived=template.derived)
    assert len(s.names) + len(s.missing) == 52
    assert all(all(p in template.offsets for p in ARKIT_FROM_ICT[n]) for n in s.names)
    assert set(s.derived) == {"browInnerUp", "eyeLookDownLeft", "eyeSquintRight", "jawRight",
                              "mouthSmileLeft"}

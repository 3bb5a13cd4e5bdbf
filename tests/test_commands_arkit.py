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
def test_an_ict_identity_gets_every_template_shape_close_to_its_truth(ict_identity, template):
    case, results, report = ict_identity
    assert set(results) == set(template.offsets)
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


def test_glb_and_usd_together_carry_the_arkit_names_and_the_same_shapes(arkit_head, template):
    """One run (``arkit --format glb,npz,usd`` on a small head with eyes and teeth: the
    ``arkit_head`` fixture) writes them all: the USD passes every usd-core validator, its
    blend shapes are the ARKit names the template makes (bound to the target's mesh in a
    SkelRoot), the glb has the same morph targets, and both read back as the same shapes
    and rest mesh."""
    pytest.importorskip("pxr", reason="usd-core is not installed: pip install 'deftransfer[usd]'")
    from helpers import usd_validation_errors
    from pxr import Usd, UsdGeom, UsdSkel

    from deftransfer.arkit import ARKIT_NAMES, arkit_shapes
    from deftransfer.io import glb_poses, read_glb, read_mesh, read_usd, usd_poses

    d = arkit_head
    names = list(arkit_shapes(template.offsets, derived=template.derived).names)
    assert len(names) == 16 and set(names) <= set(ARKIT_NAMES) and "jawOpen" in names
    usd, glb = d / "out" / "head.usd", d / "out" / "head.glb"
    assert sorted(p.name for p in (d / "out").iterdir()) == [
        "correspondence.npz", "head.glb", "head.npz", "head.usd"]
    assert usd_validation_errors(usd) == []
    stage = Usd.Stage.Open(str(usd))
    assert stage.GetDefaultPrim().IsA(UsdSkel.Root)
    (mesh,) = [p for p in Usd.PrimRange(stage.GetDefaultPrim()) if p.IsA(UsdGeom.Mesh)]
    assert list(UsdSkel.BindingAPI(mesh).GetBlendShapesAttr().Get()) == names
    target = read_mesh(d / "head.obj")
    shapes = {}
    for path, read, poses in ((usd, read_usd, usd_poses), (glb, read_glb, glb_poses)):
        rest = read(path)
        np.testing.assert_allclose(rest.V, target.V, atol=1e-6)
        got, frames = poses(path, rest)
        assert list(got) == names
        shapes[path.suffix] = np.asarray(frames)
        assert np.isfinite(shapes[path.suffix]).all()
    np.testing.assert_allclose(shapes[".usd"], shapes[".glb"], atol=1e-5)
    # jawOpen moves the chin down; it is no still pose.
    jaw = shapes[".usd"][names.index("jawOpen")] - target.V
    assert np.abs(jaw).max() > 1e-3


def test_a_correspondence_of_this_head_is_reused_and_another_is_refused(arkit_head, tmp_path,
                                                                          capsys):
    """``arkit --correspondence`` with the earlier run's file (the ``arkit_head``
    fixture's) transfers only: the same shapes to the bit, no correspondence written;
    the file of another target, or with other markers, or with correspondence settings
    (which it would ignore), is one line."""
    d = arkit_head
    kept = d / "out" / "correspondence.npz"
    code, out, _ = run_cli(["arkit", d / "head.obj", "--markers", d / "markers.yml",
                            "--correspondence", kept, "--out", tmp_path / "again", "--format",
                            "npz", "--no-html", "-q"], capsys)
    assert code == 0 and f"correspondence: reused {kept}\n" in out
    assert sorted(p.name for p in (tmp_path / "again").iterdir()) == ["head.npz"]
    with np.load(d / "out" / "head.npz") as was, np.load(tmp_path / "again" / "head.npz") as z:
        assert z.files == was.files and all(np.array_equal(z[k], was[k]) for k in z.files)
    moved = tmp_path / "moved.obj"  # another target: the head, a vertex moved
    lines = (d / "head.obj").read_text().splitlines()
    lines[0] = "v 9 9 9"
    moved.write_text("\n".join(lines) + "\n")
    fewer = tmp_path / "fewer.yml"  # other markers: one left out
    fewer.write_text("".join((d / "markers.yml").read_text().splitlines(keepends=True)[:-1]))
    for target, markers, why, *more in (
            (moved, d / "markers.yml", "made for another target than "),
            (d / "head.obj", fewer, "made with other markers than these"),
            (d / "head.obj", d / "markers.yml", "a correspondence to reuse is used as it was "
             "made, so it takes no correspondence settings (--w-identity 0.01): leave them "
             "out", "--w-identity", "0.01")):
        code, out, err = run_cli(["arkit", target, "--markers", markers, "--correspondence",
                                  kept, "--out", tmp_path / "refused", "-q", *more], capsys)
        (error,) = [e for e in err.splitlines() if e.startswith("deftransfer: error: ")]
        assert code != 0 and out == "", err
        assert f"{kept}: {why}" in error and "run deftransfer arkit without --correspondence" \
            in error
    assert not (tmp_path / "refused").exists()

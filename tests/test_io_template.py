"""The bundled template head: its files round-trip the ICT FaceKit's within 1e-5."""

import json

import numpy as np
import pytest
from helpers import DATA, needs_data

from deftransfer.errors import MeshError
from deftransfer.io.obj import read_obj, read_obj_pose
from deftransfer.io.template import read_template, template_folder

ICT = DATA / "ict-head"


@pytest.fixture(scope="module")
def template():
    return read_template()


def test_the_template_is_the_whole_head_with_named_landmarks_and_its_licence(template):
    assert template.mesh.V.shape == (26719, 3)
    assert len(template.mesh.parts.names) == 12  # materials
    assert len(template.landmarks) == len(set(template.landmark_names)) == 68
    assert template.landmark_names[48] == "right mouth corner"
    # The character's left is +x (the side eyeBlink_L closes), so iBUG point 49 is at -x.
    blink = np.linalg.norm(template.offsets["eyeBlink_L"], axis=1) > 0.5
    assert template.mesh.V[blink, 0].mean() > 0 > template.mesh.V[template.landmarks[48], 0]
    assert "MIT License" in (template.folder / "LICENSE").read_text()
    assert "ICT FaceKit" in template.credit


def test_the_derived_shapes_are_the_mirror_images_of_their_given_halves(template):
    V = template.mesh.V
    assert set(template.derived) == {"browInnerUp_R", "eyeLookDown_L", "eyeSquint_R",
                                     "jawRight", "mouthSmile_L"}
    moved = template.offsets["jawLeft"]
    mirrored = template.offsets["jawRight"]
    # A vertex and its mirror image move as mirror images of each other.
    i = np.argmax(np.linalg.norm(moved, axis=1))
    j = np.argmin(np.linalg.norm(V - V[i] * [-1, 1, 1], axis=1))
    assert np.allclose(mirrored[j], moved[i] * [-1, 1, 1], atol=1e-6)


@needs_data("ict-head/generic_neutral_mesh.obj", "ict-head/jawOpen.obj")
def test_every_shape_round_trips_the_originals_within_1e_5(template):
    neutral = read_obj(ICT / "generic_neutral_mesh.obj")
    assert np.array_equal(template.mesh.V, neutral.V)
    assert np.array_equal(template.mesh.F, neutral.F)
    # Kept xz-compressed, the neutral is the folder's OBJ file byte for byte.
    assert template.mesh.sha256 == neutral.sha256
    assert template.mesh.parts.names == neutral.parts.names
    given = [n for n in template.offsets if n not in template.derived]
    assert len(given) == 12
    for name in given:
        original = read_obj_pose(ICT / f"{name}.obj", neutral)
        assert np.abs(neutral.V + template.offsets[name] - original).max() <= 1e-5, name
    landmarks = json.loads((ICT / "vertex_indices.json").read_text())["idx_to_landmark_verts"]
    assert template.landmarks.tolist() == landmarks


def test_an_unknown_template_is_one_line():
    with pytest.raises(MeshError, match="unknown template 'mh'; the package has: arkit"):
        template_folder("mh")


def test_no_file_of_the_template_is_over_2_mb(template):
    sizes = {p.name: p.stat().st_size for p in template.folder.iterdir() if p.is_file()}
    assert "neutral.obj.xz" in sizes and max(sizes.values()) < 2_000_000, sizes
    assert template.mesh.path.name == "neutral.obj"

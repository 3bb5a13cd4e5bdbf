"""Batch manifests: read relative to their file, and every mistake one line naming the
manifest, the entry and the fix, before any work starts."""

from __future__ import annotations

import re

import pytest
from helpers import DEMO

from deftransfer.errors import ConfigError
from deftransfer.io.manifest import read_manifest

GOOD = f"""\
source: {{reference: {DEMO}/source.obj, pose_scale: 2}}
clips:
  - clips/gallop.pc2
  - {{name: walk, poses: "walk/w_*.obj", fps: 24, pose_scale: auto}}
targets:
  - {{name: tall, reference: {DEMO}/target.obj, markers: {DEMO}/markers.yml}}
  - {{name: zebra, reference: {DEMO}/target.obj, markers: ["1:2", "3:4"],
     constraints: {{still: true}}, settings: {{rotation: markers}}}}
settings: {{w_smooth: 2.0}}
output: {{formats: [pc2, obj], fps: 30}}
"""


@pytest.fixture
def folder(tmp_path):
    (tmp_path / "clips").mkdir()
    (tmp_path / "clips" / "gallop.pc2").write_bytes(b"")
    (tmp_path / "walk").mkdir()
    for i in (10, 2, 1):
        (tmp_path / "walk" / f"w_{i}.obj").write_text("")
    return tmp_path


def test_a_manifest_is_read_relative_to_its_file(folder):
    (folder / "batch.yaml").write_text(GOOD)
    m = read_manifest(folder / "batch.yaml")
    assert [c.name for c in m.clips] == ["gallop", "walk"]
    assert m.clips[0].poses == (folder / "clips" / "gallop.pc2",)
    assert [p.name for p in m.clips[1].poses] == ["w_1.obj", "w_2.obj", "w_10.obj"]
    assert (m.clips[0].pose_scale, m.clips[1].pose_scale) == (2.0, "auto")
    assert (m.clips[0].fps, m.clips[1].fps, m.fps, m.formats) == (None, 24.0, 30.0,
                                                                  ("pc2", "obj"))
    tall, zebra = m.targets
    assert tall.markers_path == DEMO / "markers.yml" and len(tall.markers) == 40
    assert zebra.markers.tolist() == [[1, 2], [3, 4]] and zebra.markers_path is None
    assert (tall.settings.w_smooth, tall.settings.rotation) == (2.0, "auto")
    assert (zebra.settings.w_smooth, zebra.settings.rotation) == (2.0, "markers")
    assert zebra.constraints.still_tolerance is not None and not tall.constraints


@pytest.mark.parametrize("old, new, message", [
    ("output:", "outputs:", r"batch.yaml: unknown key 'outputs'; the keys are source, clips, "
     r"targets, settings, output$"),
    ("fps: 24,", "fps: 24, frames: 3,", r"batch.yaml: clips\[1\]: unknown key 'frames'"),
    ("clips/gallop.pc2", "clips/trot.pc2", r"batch.yaml: clips\[0\]: .*clips/trot.pc2 is not "
     r"a file; fix the path \(relative to the manifest\)$"),
    ("walk/w_*.obj", "walk/x_*.obj", r"batch.yaml: clips\[1\].poses\[0\]: 'walk/x_\*.obj' "
     r"matches no file \(looked in .*\); check the pattern$"),
    ("  - clips/gallop.pc2", "  - walk/w_*.obj", r"clips\[0\]: 'walk/w_\*.obj' is a pattern; "
     r"name the clip: \{name: NAME, poses: 'walk/w_\*.obj'\}$"),
    ("name: walk,", "name: gallop,", r"batch.yaml: clips\[1\]: the name 'gallop' is already "
     r"used by clips\[0\]; give each clip its own name$"),
    ("name: zebra,", "name: TALL,", r"targets\[1\]: the name 'TALL' is already used by "
     r"targets\[0\]; give each target its own name$"),
    ("name: walk,", "name: ../walk,", r"clips\[1\].name: '../walk' cannot name output files"),
    ("name: walk,", "name: correspondence,", r"clips\[1\].name: 'correspondence' is the name "
     r"of the target folder's correspondence file; call the clip otherwise$"),
    ("markers: [", "marker: [", r"targets\[1\]: unknown key 'marker'"),
    (f"markers: {DEMO}/markers.yml", "markers: nowhere.yml",
     r"targets\[0\].markers: .*nowhere.yml is not a file"),
    ("rotation: markers", "rotaton: markers", r"targets\[1\]: settings: unknown setting "
     r"'rotaton'"),
    ("still: true", "stil: true", r"targets\[1\].constraints: unknown key 'stil'"),
    ("[pc2, obj]", "[pc3]", r"output.formats: unknown output format 'pc3'"),
])
def test_a_mistake_is_one_line_naming_the_entry(folder, old, new, message):
    assert old in GOOD
    (folder / "batch.yaml").write_text(GOOD.replace(old, new, 1))
    with pytest.raises(ConfigError) as err:
        read_manifest(folder / "batch.yaml")
    text = str(err.value)
    assert "\n" not in text and re.search(message, text), text


@pytest.mark.parametrize("text, message", [
    ("clips: []\n", r"needs a 'source:' mapping"),
    (f"source: {{reference: {DEMO}/source.obj}}\ntargets: []\n", r"needs a 'clips:' list"),
    (f"source: {{reference: {DEMO}/source.obj}}\nclips: [a.pc2]\n", r"needs a 'targets:' list"),
])
def test_a_manifest_needs_source_clips_and_targets(tmp_path, text, message):
    (tmp_path / "batch.yaml").write_text(text)
    with pytest.raises(ConfigError, match=message):
        read_manifest(tmp_path / "batch.yaml")

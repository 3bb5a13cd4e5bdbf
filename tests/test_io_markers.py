import re

import numpy as np
import pytest

from deftransfer.errors import MarkerError
from deftransfer.io import parse_markers, read_markers


@pytest.mark.parametrize(
    ("name", "text"),
    [
        ("m.yml", 'markers:\n  - "1:2"\n  - "3:4"\n'),
        ("m.yaml", "markers:\n  - [1, 2]\n  - [3, 4]\n"),
        ("m.yml", "markers:\n  - {1: 2}\n  - {3: 4}\n"),
        ("m.yml", "markers: {1: 2, 3: 4}\n"),
        ("m.yml", '- "1:2"\n- "3:4"\n'),
        ("m.yml", "1: 2\n3: 4\n"),
        ("m.txt", "# source target\n1 2  # a comment\n\n3 4\n"),
        ("m.cons", "2\n1, 2\n3, 4\n"),
    ],
)
def test_marker_formats(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    np.testing.assert_array_equal(read_markers(path), [[1, 2], [3, 4]])


@pytest.mark.parametrize(
    ("obj", "match"),
    [
        ([], "no markers"),
        (["1:2", "1:3"], r"source vertex 1 is given 2 different targets \[2, 3\]"),
        (["1:-2"], r"markers\[0\]: '-2' is not a vertex index|negative"),
        ([[1.5, 2]], r"markers\[0\]: 1.5 is not a vertex index"),
        (["12"], r"markers\[0\]: '12' is not a marker"),
        ([[1, 2, 3]], r"is not a \[source, target\] pair"),
        ("nonsense", "expected a list of markers"),
    ],
)
def test_bad_markers(obj, match):
    with pytest.raises(MarkerError, match=match):
        parse_markers(obj, "markers")


def test_marker_repeats_dropped():
    np.testing.assert_array_equal(parse_markers(["1:2", "1:2", "3:4"], "m"), [[1, 2], [3, 4]])


def test_bad_marker_files(tmp_path):
    (tmp_path / "bad.yml").write_text("markers: [1:2\n")
    with pytest.raises(MarkerError, match=r"bad\.yml: not valid YAML"):
        read_markers(tmp_path / "bad.yml")
    (tmp_path / "count.cons").write_text("3\n1, 2\n")
    with pytest.raises(MarkerError, match="says 3 markers but 1 follow"):
        read_markers(tmp_path / "count.cons")
    with pytest.raises(MarkerError, match="no such marker file"):
        read_markers(tmp_path / "missing.yml")


def test_config_can_serve_as_marker_file(tmp_path):
    (tmp_path / "m.txt").write_text("4 5\n")
    (tmp_path / "c.yml").write_text("source: {reference: s.obj}\ntarget: {reference: t.obj}\n"
                                    "markers: m.txt\n")
    np.testing.assert_array_equal(read_markers(tmp_path / "c.yml"), [[4, 5]])
    (tmp_path / "loop.yml").write_text("markers: loop.yml\n")
    with pytest.raises(MarkerError, match="refers to itself"):
        read_markers(tmp_path / "loop.yml")


@pytest.mark.parametrize(("name", "text"), [
    ("markers.csv", "source,target\n0,1\n2,3\n"),
    ("markers.yml", "just a sentence\n"),
    ("markers.dat", "0 1\n2 3\n"),
    ("markers.json", "{not json: [\n"),
])
def test_a_marker_file_in_an_unknown_format_lists_the_formats(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(MarkerError, match=rf"{re.escape(name)}: not a marker (list|file)") as err:
        read_markers(path)
    assert ".txt" in str(err.value) and ".cons" in str(err.value) and "YAML" in str(err.value)
    assert "\n" not in str(err.value)

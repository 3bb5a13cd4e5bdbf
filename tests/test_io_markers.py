import re
import sys

import numpy as np
import pytest
from helpers import FOLDER, put

from deftransfer.errors import MarkerError
from deftransfer.io import parse_markers, read_markers


@pytest.fixture(params=["PyYAML", "built-in"])
def yaml_reader(request, monkeypatch):
    """Each marker file test twice: read by PyYAML, then as in a Python without it (a
    stock Blender's), by deftransfer's own reader (io/yaml_subset.py)."""
    if request.param == "built-in":
        monkeypatch.setitem(sys.modules, "yaml", None)  # import yaml: ImportError
    return request.param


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
def test_marker_formats(yaml_reader, tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    np.testing.assert_array_equal(read_markers(path), [[1, 2], [3, 4]])


@pytest.mark.parametrize(
    ("obj", "match"),
    [
        (["12"], r"markers\[0\]: '12' is not a marker"),
        ([[1, 2, 3]], r"is not a \[source, target\] pair"),
        ("nonsense", "expected a list of markers"),
    ],
)
def test_a_marker_that_is_not_a_pair_is_refused(obj, match):
    with pytest.raises(MarkerError, match=match):
        parse_markers(obj, "markers")


def test_marker_repeats_dropped():
    np.testing.assert_array_equal(parse_markers(["1:2", "1:2", "3:4"], "m"), [[1, 2], [3, 4]])


BAD_MARKERS = [
    pytest.param("m.yml", None, r"m\.yml: no such marker file; check the path", id="missing"),
    pytest.param("m.yml", FOLDER, r"m\.yml: is a folder, not a marker file", id="a-folder"),
    pytest.param("m.yml", "markers: ['0:0', '1:1'\n", r"m\.yml: not valid YAML \(line 2\)",
                 id="invalid-yaml"),
    pytest.param("m.yml", "markers:\n\t- 0:0\n", r"m\.yml: not valid YAML \(line 2\): found "
                 r"character '\\t'", id="tab-in-yaml"),
    pytest.param("m.yml", b"markers: ['0:0'\xff\xfe]\n", r"m\.yml: not a text file",
                 id="not-utf8"),
    pytest.param("m.yml", "markers: ['0:0', '-3:1']\n",
                 r"m\.yml: markers\[1\]: vertex index -3 is negative \(indices are 0-based\)",
                 id="negative"),
    pytest.param("m.yml", "markers: [[0, 0], [1, -1]]\n",
                 r"m\.yml: markers\[1\]: vertex index -1 is negative", id="negative-pair"),
    pytest.param("m.txt", "0 0\n-1 4\n", r"m\.txt: line 2: vertex index -1 is negative",
                 id="txt-negative"),
    pytest.param("m.yml", "markers: [[0, 0], [1.5, 2]]\n",
                 r"m\.yml: markers\[1\]: 1\.5 is not a vertex index \(expected a whole number, "
                 r"0-based\)", id="non-integer"),
    pytest.param("m.yml", "markers: ['0:0', 'nose:tip']\n",
                 r"m\.yml: markers\[1\]: 'nose' is not a vertex index", id="names-not-indices"),
    pytest.param("m.yml", "markers: [{0: 0}, {1: 2}, {1: 3}]\n",
                 r"m\.yml: markers: source vertex 1 is given 2 different targets \[2, 3\]; "
                 r"keep one", id="two-targets"),
    pytest.param("m.yml", "markers: []\n", r"m\.yml: markers: no markers; give at least one "
                 r"source:target vertex pair", id="no-markers"),
    pytest.param("m.yml", "", r"m\.yml: no markers; give at least one", id="empty-file"),
    pytest.param("m.txt", "# only a comment\n", r"m\.txt: no markers", id="empty-txt"),
    pytest.param("m.cons", "3\n1, 2\n",
                 r"m\.cons: the first line says 3 markers but 1 follow; fix the count",
                 id="cons-count"),
    pytest.param("m.yml", "source: a.obj\n", r"m\.yml: has no 'markers:' list", id="no-key"),
    # Inputs that escaped as OverflowError, ValueError or RecursionError once.
    pytest.param("m.yml", "markers: [['" + "9" * 5000 + "', 1]]\n",
                 r"m\.yml: markers\[0\]: '9{80}…' \(5000 characters\) is not a vertex index",
                 id="5000-digit-string"),
    pytest.param("m.yml", "markers: [[" + "9" * 5000 + ", 1]]\n",
                 r"m\.yml: not valid YAML: Exceeds the limit \(4300 digits\)",
                 id="5000-digit-int"),
    pytest.param("m.yml", "markers: [[99999999999999999999999, 1]]\n",
                 r"m\.yml: markers\[0\]: vertex index 99999999999999999999999 is out of range "
                 r"\(far more than any mesh's vertex count", id="beyond-int64"),
    pytest.param("m.txt", "99999999999999999999999 1\n",
                 r"m\.txt: line 1: vertex index 99999999999999999999999 is out of range",
                 id="txt-beyond-int64"),
    pytest.param("m.yml", "markers: [{2001-02-30: 1}]\n",
                 r"m\.yml: not valid YAML: day is out of range for month", id="impossible-date"),
    pytest.param("m.yml", "markers: [!!int 1.5]\n", r"m\.yml: not valid YAML", id="yaml-tag"),
    pytest.param("m.yml", "[" * 3000 + "]" * 3000, r"m\.yml: not valid YAML: nested too deeply",
                 id="nested-too-deep"),
]


@pytest.mark.parametrize(("name", "content", "match"), BAD_MARKERS)
def test_a_bad_marker_file_is_refused_naming_the_file_and_entry(yaml_reader, tmp_path, name,
                                                                content, match):
    with pytest.raises(MarkerError, match=match):
        read_markers(put(tmp_path / name, content))


def test_config_can_serve_as_marker_file(yaml_reader, tmp_path):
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
def test_a_marker_file_in_an_unknown_format_lists_the_formats(yaml_reader, tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(MarkerError, match=rf"{re.escape(name)}: not a marker (list|file)") as err:
        read_markers(path)
    assert ".txt" in str(err.value) and ".cons" in str(err.value) and "YAML" in str(err.value)
    assert "\n" not in str(err.value)


def test_markers_yaml_reads_back(yaml_reader, tmp_path):
    from deftransfer.io import markers_yaml

    M = np.array([[5, 7], [0, 3], [12, 12]])
    path = tmp_path / "m.yml"
    path.write_text(markers_yaml(M, "two lines\nof header"))
    np.testing.assert_array_equal(read_markers(path), M)
    assert path.read_text().startswith("# two lines\n# of header\nmarkers:\n")

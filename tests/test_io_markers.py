import re
import sys

import numpy as np
import pytest
import yaml
from fuzzing import FAST, FUZZ, MARKERS_TXT, mutated, only_own_errors, write
from helpers import DATA, FOLDER, needs_data, put
from hypothesis import given
from hypothesis import strategies as st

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


# --------------------------------------------------------------------------------------
# Property-based: every accepted form, and junk (hypothesis, derandomized)

pairs_unique_sources = st.dictionaries(
    st.integers(0, 10**6), st.integers(0, 10**6), min_size=1, max_size=12
).map(lambda d: np.array(list(d.items()), np.int64).reshape(-1, 2))


def as_form(M: np.ndarray, form: str, separators: list[str]):
    items = M.tolist()
    if form == "strings":
        return [f"{s}{separators[i % len(separators)]}{t}" for i, (s, t) in enumerate(items)]
    if form == "pairs":
        return [[s, t] for s, t in items]
    if form == "mappings":
        return [{s: t} for s, t in items]
    if form == "mapping":
        return dict(items)
    # A list mixing the three entry forms.
    return [[f"{s}:{t}", [s, t], {s: t}][i % 3] for i, (s, t) in enumerate(items)]


@FAST
@given(
    M=pairs_unique_sources,
    form=st.sampled_from(["strings", "pairs", "mappings", "mapping", "mixed"]),
    separators=st.lists(st.sampled_from([":", ": ", " : ", ",", ", ", " ", "\t"]),
                        min_size=1, max_size=3),
    repeat=st.booleans(),
)
def test_marker_forms_parse_to_the_array(tmp_path, M, form, separators, repeat):
    obj = as_form(M, form, separators)
    if repeat and isinstance(obj, list):
        obj = obj + obj[:2]  # exact repeats are dropped, keeping the first occurrence
    np.testing.assert_array_equal(parse_markers(obj, "m"), M)
    # The same through a file: YAML (bare and under markers:), .txt and .cons.
    text = yaml.safe_dump({"markers": obj} if form != "mapping" else obj, sort_keys=False)
    np.testing.assert_array_equal(read_markers(write(tmp_path, "m.yml", text)), M)
    txt = "# source target\n" + "".join(f"{s}{separators[0]}{t}  # c\n" for s, t in M)
    np.testing.assert_array_equal(read_markers(write(tmp_path, "m.txt", txt)), M)
    cons = f"{len(M)}\n" + "".join(f"{s}, {t}\n" for s, t in M)
    np.testing.assert_array_equal(read_markers(write(tmp_path, "m.cons", cons)), M)


@FAST
@given(M=pairs_unique_sources, data=st.data())
def test_two_targets_for_one_source_is_refused(M, data):
    s, t = M[data.draw(st.integers(0, len(M) - 1))]
    other = data.draw(st.integers(0, 10**6).filter(lambda x: x != t))
    entries = [f"{a}:{b}" for a, b in M] + [f"{s}:{other}"]
    with pytest.raises(MarkerError, match=rf"source vertex {s} is given 2 different targets"):
        parse_markers(entries, "m")


junk_scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-(10**30), 10**30),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
    st.binary(max_size=6), st.sampled_from(["1:2", "3, 4", "-1:2", "1.5:2", "1:", ":", "1:2:3"]),
)
junk = st.recursive(
    junk_scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.tuples(inner, inner),
        st.dictionaries(st.one_of(st.integers(-5, 5), st.text(max_size=3), st.none()), inner,
                        max_size=3),
    ),
    max_leaves=12,
)


@FUZZ
@given(obj=junk)
def test_marker_junk_raises_marker_error_only(obj):
    try:
        M = parse_markers(obj, "m")
    except MarkerError as err:
        assert str(err).startswith("m")
        return
    # Junk that happens to be valid must give a valid array.
    assert M.dtype == np.int64 and M.ndim == 2 and M.shape[1] == 2 and len(M)
    assert (M >= 0).all() and len(np.unique(M[:, 0])) == len(M)


MARKERS_YML = 'markers:\n  - "0:1"\n  - [2, 3]\n  - {4: 5}\n'
MARKERS_CONS = "3\n0, 1\n2, 3\n4, 5\n"


@FUZZ
@given(
    case=st.sampled_from([("m.yml", MARKERS_YML), ("m.txt", MARKERS_TXT),
                          ("m.cons", MARKERS_CONS), ("m.yaml", MARKERS_TXT)]),
    data=st.data(),
)
def test_marker_reader_fuzz(tmp_path, case, data):
    name, seed = case
    only_own_errors(read_markers, write(tmp_path, name, data.draw(mutated(seed.encode()))))


@pytest.mark.data
@needs_data("sumner/horse-camel.cons", "sumner/horse-poses/horse-reference.obj")
def test_cons_markers_of_another_implementation_fit():
    M = read_markers(DATA / "sumner" / "horse-camel.cons")
    assert M.shape == (107, 2)
    assert M[:, 0].max() < 8431 and M[:, 1].max() < 21887

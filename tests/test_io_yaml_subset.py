"""deftransfer's own reader of the YAML its files are written in (io/yaml_subset.py), for a
Python without PyYAML: the same values as PyYAML's safe loader, the same refusals.
test_io_markers.py runs every marker file test through both readers."""

import glob
import math
from pathlib import Path

import pytest
import yaml
from helpers import DATA, ROOT

from deftransfer.io.yaml_subset import YamlSubsetError, subset_yaml_value

#: What deftransfer's files use, and the YAML 1.1 corners they may meet.
READ_ALIKE = [
    # Marker lists: quoted strings, pairs, mappings; base 60 (why marker strings are quoted).
    'markers:\n  - "12:40"  # the nose\n  - "3:7"\n', "markers:\n- '1:2'\n- '3:4'\nnext: 1\n",
    "markers: [[1, 2], [3, 4]]\n", "markers: {1: 2, 3: 4}\n", "- {1: 2}\n- {3: 4}\n",
    "- 12:40\n", "[1:2, a:b]\n", "{1:2}\n", "[a: 1]\n", "1: 2\n3: 4\n", "markers: []\n",
    # Scalars: YAML 1.1 types.
    "a: 010\nb: 0x1F\nc: 1_000\nd: +5\ne: -0\nf: 09\ng: 0b101\nh: 0o17\ni: 190:20:30\n",
    "a: 1e3\nb: 1.0e+3\nc: .5\nd: 1.\ne: .inf\nf: -.Inf\ng: 1:60\n",
    "a: yes\nb: Off\nc: ~\nd: NULL\ne:\nf: 2001-02-03\ng: true\n",
    "a: 'it''s'\nb: \"x\\ty\\u00e9\\x41\"\nc: b#c\nd: b #c\ne: -x\n",
    "f: http://x.org/a:b\ng: key with spaces\n",
    # Folding: plain and quoted scalars over lines.
    "0 1\n2 3\n", "a: x\n  y\n", "a: x\n\n  y\n", "a:\n  x\n  y\n", "- a b\n  c d\n",
    "a: 'x\n  y'\n", "a: 'x\n\n  y'\n", 'a: "x\\\n  y"\n', "a: [x\n  y]\n",
    # Structure: nesting, levels, documents, comments, line ends.
    "a:\n  b:\n  - 1\n  - 2\n  c: 3\nd: 4\n", "- - 1\n  - 2\n- - 3\n", "- x: \n  y: 1\n",
    "a:\n  - x\n  -\n  - y\n", "a:\n\n  b: 1\n", "  a: 1\n  b: 2\n", "- a\n  # c\n- b\n",
    "a: [1,\n  2]\n", "[\n1,\n2\n]\n", "{\n a: 1,\n b: 2  # c\n}\n", "{a: [1, 2], b}\n",
    "[a, b, ]\n", "a:  [1, 2]   # c\n", "'a': 1\n\"b\": [2]\n", "---\n- 1\n", "--- [1]\n",
    "- 1\n...\n", "# c\n\n# d\n", "", "\ufeffa: 1\r\nb: 2\r\n", "- '\ta'\n",
]

#: Not YAML, or not YAML of one document: both refuse them.
REFUSED_ALIKE = [
    "a: b: c\n", "a: - b\n", "a: x:\n", "a: x\n  y: 1\n", "- 1\n-2\n", "1: 2\n3\n",
    "a: 1\n b: 2\n", "a:\n  b: 1\n c: 2\n", "- a\nb: 1\n", "a: 1\n- b\n", "a: 'x\n",
    "a: {b: 1\n", "- [1, 2\n- 3\n", "a: [1, 2] x\n", 'a: "b" c\n', "[a, b]]\n",
    "---\na: 1\n---\nb: 2\n", "a: 1\n...\nb\n", "a:\tb\n", "a: b\t\n", "\t# c\n", "[1,\t2]\n",
    "a:\n \t- 1\n", "@a\n",
]


def same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a):
        return math.isnan(b)
    return type(a) is type(b) and (a == b if not isinstance(a, (list, dict)) else
                                   repr(a) == repr(b))


@pytest.mark.parametrize("text", READ_ALIKE)
def test_the_subset_reads_as_pyyaml_does(text):
    assert same(subset_yaml_value(text), yaml.safe_load(text))


@pytest.mark.parametrize("text", REFUSED_ALIKE)
def test_what_pyyaml_refuses_is_refused(text):
    with pytest.raises(yaml.YAMLError):
        yaml.safe_load(text)
    with pytest.raises(YamlSubsetError):
        subset_yaml_value(text)


def test_the_tab_and_the_unclosed_list_are_refused_as_pyyaml_words_it():
    with pytest.raises(YamlSubsetError) as err:
        subset_yaml_value("markers:\n\t- 0:0\n")
    assert (err.value.line, err.value.problem) == (1, "found character '\\t' that cannot "
                                                      "start any token")
    with pytest.raises(YamlSubsetError, match=r"line 2: expected ',' or '\]', but got "
                                              r"'<stream end>'"):
        subset_yaml_value("markers: ['0:0', '1:1'\n")


@pytest.mark.parametrize(("text", "what"), [
    ("a: &x 1\nb: *x\n", "anchors"), ("- *x\n", "aliases"), ("a: !!int 1\n", "tags"),
    ("a: |\n  x\n", "block scalars"), ("a: >\n  x\n", "folded block scalars"),
    ("? a\n: b\n", "complex keys"), ("%YAML 1.1\n---\na: 1\n", "directives"),
])
def test_yaml_beyond_the_subset_is_refused_saying_what_and_the_fix(text, what):
    with pytest.raises(YamlSubsetError, match=rf"{what} \(.*\) are YAML that deftransfer "
                                              "reads only with PyYAML; write the value out, "
                                              "or install PyYAML"):
        subset_yaml_value(text)


@pytest.mark.parametrize(("text", "error"), [
    ("a: 2001-02-30\n", ValueError), ("a: " + "9" * 5000 + "\n", ValueError),
    ("[" * 101 + "]" * 101, RecursionError), ("a:\n" + "  " * 0 + "- " * 101 + "x\n",
                                               RecursionError)])
def test_impossible_values_and_deep_nesting_raise_what_pyyaml_raises(text, error):
    with pytest.raises(error):
        subset_yaml_value(text, max_depth=100)


def test_every_yaml_file_deftransfer_ships_or_reads_reads_alike():
    files = [*glob.glob(str(ROOT / "configs" / "*.y*ml")),
             *glob.glob(str(ROOT / "deftransfer" / "**" / "*.y*ml"), recursive=True),
             *glob.glob(str(DATA / "**" / "*.y*ml"), recursive=True)]
    assert len(files) >= 6
    for name in files:
        text = Path(name).read_text(encoding="utf-8")
        assert same(subset_yaml_value(text), yaml.safe_load(text)), name

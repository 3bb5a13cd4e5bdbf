"""Property-based and fuzz tests of the file readers (hypothesis, derandomized).

* The OBJ reader/writer round trip keeps faces exactly and vertices to the
  documented precision (``io.SIGNIFICANT_DIGITS`` significant digits relative to
  the largest coordinate magnitude).
* The marker parser turns every accepted form into the right array and rejects
  junk with a :class:`MarkerError` only.
* Random bytes and mutations of valid files make the readers raise the
  project's own errors only: never IndexError, UnicodeDecodeError, a bare
  ValueError and the like.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers import QUAD_OBJ
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from deftransfer.errors import DeftransferError, MarkerError
from deftransfer.io import (
    SIGNIFICANT_DIGITS,
    obj_bytes,
    parse_markers,
    read_config,
    read_markers,
    read_obj,
    read_obj_pose,
)

# Fixed, bounded runs: the same examples every time, the whole file in a few seconds.
# Half the examples of 120 / 250 reach the same lines and branches of deftransfer.io but
# four that the readers' own tables pin (an empty and a binary OBJ, impossible YAML values).
FAST = settings(
    derandomize=True,
    deadline=None,
    max_examples=60,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    database=None,
)
FUZZ = settings(FAST, max_examples=125)


def write(folder: Path, name: str, data: bytes | str) -> Path:
    path = folder / name
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return path


# --------------------------------------------------------------------------------------
# OBJ round trip


@st.composite
def obj_meshes(draw):
    """An OBJ file's text and what it holds: vertices, polygons, optional vt/vn/negatives."""
    n = draw(st.integers(3, 10))
    exponent = draw(st.integers(-9, 9))  # the mesh's overall scale (its units)
    mantissas = draw(
        st.lists(st.floats(-1, 1, allow_nan=False, width=64), min_size=3 * n, max_size=3 * n)
    )
    # Per-vertex magnitudes spread over a few decades inside the mesh.
    spread = draw(st.lists(st.integers(-4, 0), min_size=n, max_size=n))
    V = np.array(mantissas).reshape(n, 3) * (10.0 ** np.array(spread))[:, None] * 10.0**exponent
    polygons = draw(
        st.lists(
            st.lists(st.integers(0, n - 1), min_size=3, max_size=6), min_size=1, max_size=8
        )
    )
    layout = draw(st.sampled_from(["v", "v/vt", "v//vn", "v/vt/vn"]))
    negative = draw(st.sampled_from(["none", "all", "some"]))
    n_vt = n_vn = 0
    lines = ["# a random mesh", "o thing"]
    lines += ["v " + " ".join(repr(float(x)) for x in row) for row in V]
    if "vt" in layout:
        n_vt = draw(st.integers(1, 4))
        lines += [f"vt {i / 4} {1 - i / 4}" for i in range(n_vt)]
    if "vn" in layout:
        n_vn = draw(st.integers(1, 4))
        lines += [f"vn 0 {i % 2} {1 - i % 2}" for i in range(n_vn)]
    lines.append("g part\nusemtl skin\ns 1")
    flags = draw(st.lists(st.booleans(), min_size=6 * len(polygons), max_size=6 * len(polygons)))
    k = 0
    for poly in polygons:
        corners = []
        for j, v in enumerate(poly):
            rel = negative == "all" or (negative == "some" and flags[k])
            k += 1
            vi = str(v - n) if rel else str(v + 1)  # every v line comes before the faces
            t = str(j % n_vt + 1) if n_vt else ""
            nn = str(-(j % n_vn) - 1 if rel else j % n_vn + 1) if n_vn else ""
            corners.append({"v": vi, "v/vt": f"{vi}/{t}", "v//vn": f"{vi}//{nn}",
                            "v/vt/vn": f"{vi}/{t}/{nn}"}[layout])
        lines.append("f " + " ".join(corners))
    eol = draw(st.sampled_from(["\n", "\r\n"]))
    F = np.array([[p[0], p[j], p[j + 1]] for p in polygons for j in range(1, len(p) - 1)])
    return eol.join(lines) + eol, V, F, polygons


def precision(V: np.ndarray) -> float:
    """The documented round-trip precision: half a unit in the 9th significant digit of
    the largest coordinate magnitude (plus float rounding)."""
    top = float(np.abs(V).max())
    if top == 0:
        return 0.0
    unit = 10.0 ** (math.floor(math.log10(top)) + 1 - SIGNIFICANT_DIGITS)
    return 0.5 * unit * (1 + 1e-6) + 4 * np.spacing(top)


@FAST
@given(case=obj_meshes())
def test_obj_round_trip(tmp_path, case):
    text, V, F, polygons = case
    mesh = read_obj(write(tmp_path, "m.obj", text))
    np.testing.assert_array_equal(mesh.V, V)  # repr() of a float64 reads back exactly
    np.testing.assert_array_equal(mesh.F, F)
    assert mesh.polygon_sizes.tolist() == [len(p) for p in polygons]

    data = obj_bytes(mesh, mesh.V)
    again = read_obj(write(tmp_path, "again.obj", data))
    np.testing.assert_array_equal(again.F, mesh.F)
    assert again.polygon_sizes.tolist() == mesh.polygon_sizes.tolist()
    err = float(np.abs(again.V - V).max())
    assert err <= precision(V), (err, precision(V), float(np.abs(V).max()))
    # Everything but v/vn records is kept byte for byte (faces, vt, groups, line endings).
    def rest(b: bytes) -> list[bytes]:
        return [ln for ln in b.split(b"\n") if not ln.startswith((b"v ", b"vn "))]

    assert rest(data) == rest(text.encode())
    # Writing depends on the positions given, not on the mesh's own: the mesh as first
    # read and as read back (other positions, the same layout) write the same bytes.
    assert obj_bytes(mesh, again.V) == obj_bytes(again, again.V)


@FAST
@given(
    exponent=st.integers(-12, 15),
    digits=st.lists(st.integers(-(10**9), 10**9), min_size=9, max_size=9),
)
def test_writer_precision_is_relative_at_every_scale(tmp_path, exponent, digits):
    """Whatever the units, coordinates keep 9 significant digits of the largest one."""
    V = np.array(digits, float).reshape(3, 3) * 10.0 ** (exponent - 9)
    if not np.abs(V).max():
        V[0, 0] = 10.0**exponent
    mesh = read_obj(write(tmp_path, "m.obj", "v " + "\nv ".join(
        " ".join(repr(float(x)) for x in row) for row in V) + "\nf 1 2 3\n"))
    again = read_obj(write(tmp_path, "again.obj", obj_bytes(mesh, V)))
    assert float(np.abs(again.V - V).max()) <= precision(V)


# --------------------------------------------------------------------------------------
# Marker parser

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


# --------------------------------------------------------------------------------------
# Readers fed random bytes and mutated valid files

# The cube of helpers.QUAD_OBJ (quads, vt, vn, a material, negative indices) with its faces in
# every corner form: v, v/vt, v//vn, v/vt/vn, mixed within the file.
CUBE_OBJ = QUAD_OBJ[: QUAD_OBJ.index("usemtl")] + """\
usemtl skin
s off
f 1/1/1 4/2/1 3/3/1 2/1/1
f 5/1/2 6/2/2 7/3/2 8/1/2
f 1//1 2//1 6//1 5//1
g side
f 2 3 7 6
f 3/1 4/2 8/3 7/1
f -8 -4 -1 -5
"""
MARKERS_YML = 'markers:\n  - "0:1"\n  - [2, 3]\n  - {4: 5}\n'
MARKERS_TXT = "# source target\n0 1  # nose\n2 3\n\n4, 5\n"
MARKERS_CONS = "3\n0, 1\n2, 3\n4, 5\n"
CONFIG_YML = (
    "source:\n  reference: src.obj\n  poses: [p1.obj, p2.obj]\n  pose_scale: auto\n"
    "target:\n  reference: tgt.obj\n  poses: []\n"
    "markers: ['0:1', '2:3']\nsettings:\n  w_identity: 0.01\n"
)

JUNK_TOKENS = [
    b"nan", b"-inf", b"1e999", b"-0", b"0", b"-99999999999999999999999", b"1" * 5000, b"//",
    b"/", b"///", b"f", b"v", b"vn", b"vt", b"\0", b"\xff\xfe", b"\xe2\x82", b"#", b"\t",
    b"\r", b"\n", b" ", b":", b",", b"[", b"]", b"{", b"}", b"- ", b"!!python/object:os.system",
    b"!!int 1.5", b"!!binary x", b"&a [*a]", b"*x", b"? [1]\n: 2", b"2001-02-30", b"markers:",
    b"source:", b"reference:", b"\"", b"'", b"%YAML 1.1", b"---", b"...", b"<<: 1",
    b"[" * 3000, b"1/2/3/4", b"1.5", b"0x10", b"\xc3\xa9", b"99999999999999999999999",
    b'"\\0"', b'"\\x00"', b"~nosuchuser/", b".inf", b".nan", b"m.txt", b"/",
]


@st.composite
def mutated(draw, seed: bytes):
    """``seed`` after a few random edits (or entirely random bytes)."""
    if draw(st.integers(0, 9)) == 0:
        return draw(st.binary(max_size=300))
    data = seed
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "truncate", "delete", "duplicate", "insert", "swap"]))
        lines = data.split(b"\n")
        if op == "flip" and data:
            i = draw(st.integers(0, len(data) - 1))
            data = data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1 :]
        elif op == "truncate":
            data = data[: draw(st.integers(0, len(data)))]
        elif op == "delete" and lines:
            i = draw(st.integers(0, len(lines) - 1))
            data = b"\n".join(lines[:i] + lines[i + 1 :])
        elif op == "duplicate" and lines:
            i = draw(st.integers(0, len(lines) - 1))
            data = b"\n".join(lines[: i + 1] + lines[i:])
        elif op == "insert":
            i = draw(st.integers(0, len(data)))
            data = data[:i] + draw(st.sampled_from(JUNK_TOKENS)) + data[i:]
        elif op == "swap" and len(lines) > 1:
            i = draw(st.integers(0, len(lines) - 2))
            lines[i], lines[i + 1] = lines[i + 1], lines[i]
            data = b"\n".join(lines)
    return data


def only_own_errors(read, path: Path) -> None:
    try:
        read(path)
    except DeftransferError as err:
        message = str(err)
        assert message and "\n" not in message, message  # the CLI prints it on one line
        assert path.parent.name in message, message  # it names the file


@FUZZ
@given(data=mutated(CUBE_OBJ.encode()))
def test_obj_reader_fuzz(tmp_path, data):
    only_own_errors(read_obj, write(tmp_path, "m.obj", data))


@pytest.fixture(scope="module")
def cube_reference(tmp_path_factory):
    return read_obj(write(tmp_path_factory.mktemp("ref"), "ref.obj", CUBE_OBJ))


@FUZZ
@given(data=mutated(CUBE_OBJ.encode()))
def test_pose_reader_fuzz(tmp_path, cube_reference, data):
    only_own_errors(lambda p: read_obj_pose(p, cube_reference), write(tmp_path, "p.obj", data))


@FUZZ
@given(
    case=st.sampled_from([("m.yml", MARKERS_YML), ("m.txt", MARKERS_TXT),
                          ("m.cons", MARKERS_CONS), ("m.yaml", MARKERS_TXT)]),
    data=st.data(),
)
def test_marker_reader_fuzz(tmp_path, case, data):
    name, seed = case
    only_own_errors(read_markers, write(tmp_path, name, data.draw(mutated(seed.encode()))))


CONFIG_WITH_FILE_YML = (
    'source: {reference: "src.obj", poses: "p1.obj"}\ntarget: {reference: tgt.obj}\n'
    "markers: m.txt\n"
)


@FUZZ
@given(seed=st.sampled_from([CONFIG_YML, CONFIG_WITH_FILE_YML]), data=st.data())
def test_config_reader_fuzz(tmp_path, seed, data):
    write(tmp_path, "m.txt", MARKERS_TXT)
    only_own_errors(read_config, write(tmp_path, "job.yml", data.draw(mutated(seed.encode()))))

import math
import re

import numpy as np
import pytest
from fuzzing import FAST, FUZZ, mutated, only_own_errors, write
from helpers import (
    FOLDER,
    MARKERS,
    QUAD_OBJ,
    bend,
    cylinder,
    icosphere,
    obj_text,
    put,
    rel_error,
    transfer_files,
    write_obj_text,
)
from hypothesis import given
from hypothesis import strategies as st

from deftransfer.errors import MeshError, PoseError
from deftransfer.io import (
    SIGNIFICANT_DIGITS,
    obj_bytes,
    read_obj,
    read_obj_pose,
    recomputed_normals,
)
from deftransfer.output import write_bytes_atomic


def test_quads_with_vt_vn_and_negative_indices(tmp_path):
    path = tmp_path / "cube.obj"
    path.write_text(QUAD_OBJ)
    mesh = read_obj(path)
    assert mesh.V.shape == (8, 3) and mesh.F.shape == (12, 3)
    assert mesh.has_polygons and mesh.polygon_sizes.tolist() == [4] * 6
    assert mesh.F[-2:].tolist() == [[0, 4, 7], [0, 7, 3]]  # negative indices resolved
    # Every triangle of the closed cube faces outward.
    c = mesh.V[mesh.F].mean(1) - 0.5
    a, b, d = (mesh.V[mesh.F[:, k]] for k in range(3))
    n = np.cross(b - a, d - a)
    assert (np.einsum("ij,ij->i", n, c) > 0).all()


def test_writer_keeps_layout_and_recomputes_normals(tmp_path):
    path = tmp_path / "cube.obj"
    path.write_text(QUAD_OBJ)
    mesh = read_obj(path)
    V2 = mesh.V * 2 + [1, 2, 3]
    out = tmp_path / "out.obj"
    write_bytes_atomic(out, obj_bytes(mesh, V2, header="made by a test"))
    text = out.read_text()
    assert text.startswith("# made by a test\n# a unit cube")
    src_lines = [ln for ln in QUAD_OBJ.splitlines() if not ln.startswith(("v ", "vn "))]
    out_lines = [ln for ln in text.splitlines()[1:] if not ln.startswith(("v ", "vn "))]
    assert out_lines == src_lines  # faces, vt, materials, groups kept as written
    again = read_obj(out)
    np.testing.assert_allclose(again.V, V2, atol=1e-7)
    np.testing.assert_array_equal(again.F, mesh.F)
    N = recomputed_normals(mesh, V2)  # flat-shaded cube: one normal per face, unchanged
    expected = [[0, 0, -1], [0, 0, 1], [0, -1, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0]]
    np.testing.assert_allclose(N, expected, atol=1e-12)


def test_smooth_normals_are_the_vertex_normals(tmp_path, rng):
    from deftransfer.geometry import vertex_normals

    V, F = icosphere(1)
    normals = "".join(f"vn {x} {y} {z}\n" for x, y, z in V)
    faces = "".join(f"f {a}//{a} {b}//{b} {c}//{c}\n" for a, b, c in F + 1)
    path = tmp_path / "smooth.obj"
    path.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in V) + normals + faces)
    mesh = read_obj(path)
    V2 = V + 0.05 * rng.standard_normal(V.shape)
    np.testing.assert_array_equal(recomputed_normals(mesh, V2), vertex_normals(V2, F))


def test_round_trip_precision_is_relative(tmp_path):
    V, F = icosphere(1)
    for scale in (1e-4, 1.0, 1e5):
        p = write_obj_text(tmp_path / "s.obj", V * scale, F)
        mesh = read_obj(p)
        out = tmp_path / "o.obj"
        write_bytes_atomic(out, obj_bytes(mesh, mesh.V))
        np.testing.assert_allclose(read_obj(out).V, V * scale, rtol=0, atol=1e-8 * scale)


def test_output_depends_on_the_values_only(tmp_path, sphere):
    V, F = sphere
    mesh = read_obj(write_obj_text(tmp_path / "s.obj", V, F))
    # The same values in another memory layout give the same bytes.
    assert obj_bytes(mesh, np.asfortranarray(V * 1.5)) == obj_bytes(mesh, V * 1.5)
    assert b"-0.000" not in obj_bytes(mesh, np.zeros_like(V) * -1.0)
    # Pinned: one decimal places count for the whole file, from its largest coordinate.
    path = tmp_path / "t.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    values = np.array([[0.1, -2.5, 1e-7], [1 / 3, 0, -0.0], [123456.789, 2, 3]])
    assert obj_bytes(read_obj(path), values) == (
        b"v       0.100      -2.500       0.000\nv       0.333       0.000       0.000\n"
        b"v  123456.789       2.000       3.000\nf 1 2 3\n")


def test_crlf_files_stay_crlf(tmp_path):
    path = tmp_path / "crlf.obj"
    path.write_bytes(b"v 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\nf 1 2 3\r\n")
    mesh = read_obj(path)
    data = obj_bytes(mesh, mesh.V + 1)
    assert data.count(b"\r\n") == 4 and b"\n" not in data.replace(b"\r\n", b"")


def test_pose_reader_reads_the_positions_of_a_reposed_reference(tmp_path, sphere):
    V, F = sphere
    ref = read_obj(write_obj_text(tmp_path / "ref.obj", V, F))
    pose = read_obj_pose(write_obj_text(tmp_path / "p.obj", V * 2, F), ref)
    np.testing.assert_allclose(pose, V * 2)


V3 = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"
VT_VN = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\n"
BAD_MESHES = [
    pytest.param(None, r"bad\.obj: no such mesh file; check the path", id="missing"),
    pytest.param(FOLDER, r"bad\.obj: is a folder, not a mesh file", id="a-folder"),
    pytest.param("", r"bad\.obj: the file is empty", id="empty"),
    pytest.param(" \n\t\n", r"bad\.obj: the file is empty", id="blank"),
    pytest.param(b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR" + bytes(range(256)),
                 r"bad\.obj: is a binary file, not a text OBJ mesh", id="binary-garbage"),
    pytest.param(bytes(range(1, 256)) * 3, r"bad\.obj: no vertices \('v' lines\)",
                 id="garbage-without-nul"),
    pytest.param("f 1 2 3\n", r"bad\.obj: no vertices \('v' lines\); is this an OBJ mesh\?",
                 id="faces-only"),
    pytest.param(V3, r"bad\.obj: no faces \('f' lines\): it holds 3 vertices; deftransfer "
                 r"needs a surface mesh",
                 id="no-faces"),
    pytest.param(V3 + "f 1 2 4\n", r"bad\.obj: line 4: vertex index 4 is out of range \(the "
                 r"file has 3 vertex records; OBJ indices start at 1\)", id="index-out-of-range"),
    pytest.param(V3 + "f 1 2 -4\n", r"bad\.obj: line 4: vertex index -4 is out of range",
                 id="negative-index-out-of-range"),
    pytest.param(V3 + "f 0 1 2\n", r"bad\.obj: line 4: vertex index 0 is out of range",
                 id="index-zero"),
    pytest.param(V3 + "vn 0 0 1\nf 1//1 2//1 3//2\n", r"bad\.obj: line 5: normal index 2 is out "
                 r"of range \(the file has 1 normal records; OBJ indices start at 1\)",
                 id="normal-index-out-of-range"),
    # Indices beyond int64 escaped as OverflowError once, in each corner form.
    pytest.param(V3 + "f 1 2 99999999999999999999999\n",
                 r"bad\.obj: line 4: face corner '9+' has an index out of range \(far more than "
                 r"the file's records; OBJ indices start at 1\)", id="huge-index"),
    pytest.param(VT_VN + "f 1/1 2/1 -99999999999999999999999/1\n",
                 r"bad\.obj: line 6: face corner '-9+/1' has an index out of range",
                 id="huge-negative-index-v-vt"),
    pytest.param(VT_VN + "f 1//1 2//1 3//99999999999999999999999\n",
                 r"bad\.obj: line 6: face corner '3//9+' has an index out of range",
                 id="huge-normal-index"),
    pytest.param("v 0 0 0\nv 1 0 zero\nv 0 1 0\nf 1 2 3\n",
                 r"bad\.obj: line 2: a vertex needs three numbers, found 'v 1 0 zero'",
                 id="non-numeric"),
    pytest.param("v 0 0 0\nv 1 0\nv 0 1 0\nf 1 2 3\n",
                 r"bad\.obj: line 2: a vertex needs three numbers", id="two-coordinates"),
    pytest.param("v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n",
                 r"bad\.obj: line 2: a vertex coordinate is not finite \('v 1 0 nan'\)", id="nan"),
    pytest.param("v 0 0 0\nv 1 0 0\nv 0 -inf 0\nf 1 2 3\n",
                 r"bad\.obj: line 3: a vertex coordinate is not finite", id="inf"),
    pytest.param("v 0 0 0\nv 1e999 0 0\nv 0 1 0\nf 1 2 3\n",
                 r"bad\.obj: line 2: a vertex coordinate is not finite", id="overflow"),
    pytest.param(V3 + "f 1 2 3\nf 1 2\n", r"bad\.obj: line 5: a face needs at least 3 vertices, "
                 r"found 2 \('f 1 2'\)", id="two-corner-face"),
    pytest.param(V3 + "f 1 2 3/x\n", r"bad\.obj: line 4: malformed face corner '3/x'",
                 id="bad-corner"),
]


@pytest.mark.parametrize(("content", "match"), BAD_MESHES)
def test_a_bad_mesh_file_is_refused_naming_the_file_and_line(tmp_path, content, match):
    with pytest.raises(MeshError, match=match):
        read_obj(put(tmp_path / "bad.obj", content))


def bad_pose(path, V, F, kind: str):
    """A pose file of the reference (V, F) broken in the way ``kind`` says."""
    P = bend(V, 0.3)
    if kind == "fewer":
        write_obj_text(path, *icosphere(1))
    elif kind == "more":
        write_obj_text(path, np.vstack([P, [[0.0, 0.0, 0.0]]]), F)
    elif kind == "flipped":
        write_obj_text(path, P, F[:, [0, 2, 1]])
    elif kind == "nan":
        P[5, 1] = np.nan
        write_obj_text(path, P, F)  # the reference's face lines: only the v records are parsed
    elif kind == "inf-with-uvs":
        P[0, 0] = np.inf
        lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in P.tolist()] + ["vt 0 0"]
        lines += [f"f {a}/1 {b}/1 {c}/1" for a, b, c in F + 1]  # other face lines: parsed in full
        path.write_text("\n".join(lines) + "\n")
    return path


BAD_POSES = [
    pytest.param("missing", MeshError, r"missing\.obj: no such mesh file", id="missing"),
    pytest.param("fewer", PoseError, r"fewer\.obj: has 42 vertices, the source reference "
                 r"\(src\.obj\) has 162; a pose must be the reference mesh re-posed", id="fewer"),
    pytest.param("more", PoseError, r"more\.obj: has 163 vertices, the source reference "
                 r"\(src\.obj\) has 162", id="more"),
    pytest.param("flipped", PoseError, r"flipped\.obj: its faces differ from the source "
                 r"reference \(src\.obj\); a pose must keep the reference's connectivity",
                 id="connectivity"),
    pytest.param("nan", MeshError, r"nan\.obj: line 6: a vertex coordinate is not finite",
                 id="nan"),
    pytest.param("inf-with-uvs", MeshError, r"inf-with-uvs\.obj: line 1: a vertex coordinate "
                 r"is not finite", id="inf"),
]


@pytest.mark.parametrize(("kind", "error", "match"), BAD_POSES)
def test_a_bad_pose_file_is_refused_naming_it_and_the_reference(tmp_path, sphere, kind, error,
                                                                match):
    V, F = sphere
    reference = read_obj(write_obj_text(tmp_path / "src.obj", V, F))
    with pytest.raises(error, match=match):
        read_obj_pose(bad_pose(tmp_path / f"{kind}.obj", V, F, kind), reference)


def _pywavefront_mesh(path):
    import logging

    pywavefront = pytest.importorskip("pywavefront")
    logging.getLogger("pywavefront").setLevel(logging.ERROR)
    scene = pywavefront.Wavefront(str(path), collect_faces=True, create_materials=True)
    F = np.concatenate([np.array(m.faces, np.int64) for m in scene.mesh_list])
    return np.array(scene.vertices), F


def _triangle_set(F):
    F = np.sort(F, axis=1)
    return F[np.lexsort(F.T[::-1])]


@pytest.mark.parametrize(
    "relative",
    ["deftransfer/demo/source.obj", "deftransfer/demo/target.obj",
     "data:lowpoly/cat/cat_reference.obj", "data:lowpoly/dog/dog_reference.obj"],
)
def test_reader_agrees_with_pywavefront(relative):
    """pywavefront (the design card's loader) as an independent oracle for our reader."""
    from helpers import DATA, ROOT

    path = DATA / relative[5:] if relative.startswith("data:") else ROOT / relative
    if not path.exists():
        pytest.skip(f"{path} not found")
    V, F = _pywavefront_mesh(path)
    mesh = read_obj(path)
    np.testing.assert_array_equal(mesh.V, V)
    np.testing.assert_array_equal(_triangle_set(mesh.F), _triangle_set(F))


def test_surface_has_the_uvs_and_materials(tmp_path):
    from deftransfer.io import obj_surface

    path = tmp_path / "cube.obj"
    path.write_text(QUAD_OBJ.replace("usemtl skin\ns off\n", "s off\n")
                    .replace("g side\n", "usemtl skin\ng side\n"))
    surface = obj_surface(read_obj(path))
    np.testing.assert_array_equal(surface.uv, [[0, 0], [1, 0], [1, 1], [0, 1]])
    assert surface.corner_vt.tolist() == [0, 3, 2, 1] + [0, 1, 2, 3] * 5
    assert surface.material_names == ("skin",)
    assert surface.polygon_material.tolist() == [-1, -1, -1, 0, 0, 0]  # none before usemtl
    assert surface.material_libraries == (tmp_path / "cube.mtl",)


@pytest.mark.parametrize(("statements", "kind", "names", "of_polygon"), [
    # objects win over groups and materials when the file names several
    (["o head\ng skin\nusemtl a", "o eyes\ng eye\nusemtl a"], "object", ("head", "eyes"),
     [0, 0, 0, 1, 1, 1]),
    (["g skin\nusemtl a", "g eye\nusemtl a"], "group", ("skin", "eye"), [0, 0, 0, 1, 1, 1]),
    # one object of several materials: the materials; faces before any statement are ""
    (["o one", "usemtl b"], "material", ("", "b"), [0, 0, 0, 1, 1, 1]),
    (["o one", ""], "object", ("one",), [0] * 6),
])
def test_parts_are_the_files_objects_groups_or_materials(tmp_path, statements, kind, names,
                                                         of_polygon):
    from deftransfer.io.obj import obj_polygon_arrays, reread_obj
    text = QUAD_OBJ.replace("usemtl skin\n", "").replace("g side\n", "")
    head, rest = text.split("\nf ", 1)
    polys = ["f " + f for f in rest.split("\nf ")]
    text = "\n".join([head, statements[0], *polys[:3], statements[1], *polys[3:]])
    path = tmp_path / "parts.obj"
    path.write_text(text)
    mesh = read_obj(path)
    assert mesh.parts.kind == kind and mesh.parts.names == names
    np.testing.assert_array_equal(mesh.parts.of_triangle, np.repeat(of_polygon, 2))
    again = reread_obj(path, V=mesh.V, F=mesh.F, sha256=mesh.sha256,
                       layout=obj_polygon_arrays(mesh))
    np.testing.assert_array_equal(again.parts.of_triangle, mesh.parts.of_triangle)


def test_surface_of_a_bad_uv_index(tmp_path):
    from deftransfer.io import obj_surface

    path = tmp_path / "bad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/2\n")
    with pytest.raises(MeshError, match=r"line 5: texture coordinate index 2 is out of range"):
        obj_surface(read_obj(path))


def test_results_name_the_targets_material_files_from_their_folder(tmp_path):
    from deftransfer.io import with_materials_for

    (tmp_path / "tgt").mkdir()
    (tmp_path / "tgt" / "t.mtl").write_text("newmtl red\nmap_Kd tex.png\n")
    (tmp_path / "tgt" / "other.mtl").write_text("newmtl blue\n")
    path = tmp_path / "tgt" / "t.obj"
    path.write_bytes(b"# a target\r\nmtllib t.mtl other.mtl\r\nmtllib missing.mtl\r\n"
                     b"mtllib /abs/x.mtl\r\nusemtl red\r\nv 0 0 0\r\nv 1 0 0\r\nv 0 1 0\r\n"
                     b"f 1 2 3\r\n")
    mesh = read_obj(path)
    out = tmp_path / "results" / "run 1"
    moved = with_materials_for(mesh, out)
    text = obj_bytes(moved, mesh.V).decode()
    assert "mtllib ../../tgt/t.mtl ../../tgt/other.mtl\r\n" in text
    assert "mtllib missing.mtl\r\n" in text and "mtllib /abs/x.mtl\r\n" in text
    for name in ("../../tgt/t.mtl", "../../tgt/other.mtl"):
        assert (out / name).resolve().is_file()
    assert b"\r\nmtllib t.mtl other.mtl\r\n" in obj_bytes(mesh, mesh.V)  # mesh unchanged
    assert with_materials_for(mesh, tmp_path / "tgt") is mesh  # beside the target: as written


def test_streamed_objs_and_lazy_obj_poses(tmp_path, sphere):
    from deftransfer.io import PoseSet
    from deftransfer.io.obj import obj_poses, obj_sink
    from deftransfer.io.sinks import written_files

    V, F = sphere
    mesh = read_obj(write_obj_text(tmp_path / "ball.obj", V, F))
    poses = PoseSet(mesh=mesh, V_poses=np.stack([bend(V, a) for a in (0.1, 0.5, -0.7, 1.1)]),
                    names=("a", "b", "c", "d"), comments=("1", "2", "3", "4"))
    one_by_one = {f"{n}.obj": obj_bytes(mesh, X, c) for n, X, c in
                  zip(poses.names, poses.V_poses, poses.comments, strict=True)}
    for chunk in (1, 3):
        assert dict(written_files(obj_sink, poses, chunk)) == one_by_one
    pose = write_obj_text(tmp_path / "p.obj", bend(V, 0.5), F)
    names, frames = obj_poses(pose, mesh)  # checked now and held as read ...
    write_obj_text(pose, bend(V, -0.5), F)
    assert names == ["p"] and frames.shape == (1, len(V), 3)
    np.testing.assert_allclose(frames[0], bend(V, 0.5), atol=1e-6)
    frames.release()  # ... until let go: then read again when asked for
    np.testing.assert_allclose(frames[0], bend(V, -0.5), atol=1e-6)


SQUARE = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvn 0 0 1\n"


@pytest.mark.parametrize("faces", [
    pytest.param("f 1 2 \\\n  4 3\n", id="continued-line"),
    pytest.param("f 1 2 \\\r\n4 3\r\n", id="continued-crlf-line"),
    pytest.param("f 1 2 4 3 # a quad\n", id="inline-comment"),
    pytest.param("f 1//1 2//1 4 3\n", id="mixed-corner-forms"),
    pytest.param("f 1 2//1 4//1 3//1\n", id="mixed-corner-forms-equal-total"),
    pytest.param("f -4 -3 -1 -2\n", id="negative-indices"),
])
def test_wild_face_syntax_reads_as_the_plain_quad(tmp_path, faces):
    mesh = read_obj(put(tmp_path / "wild.obj", SQUARE + faces))
    assert mesh.F.tolist() == [[0, 1, 3], [0, 3, 2]]
    assert mesh.polygon_sizes.tolist() == [4]


def test_an_inline_comment_after_a_vertex_is_a_comment(tmp_path):
    mesh = read_obj(put(tmp_path / "c.obj", "v 0 0 0 # origin\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"))
    assert mesh.V.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0]]


@pytest.mark.parametrize("encoding", ["utf-8-sig", "utf-16", "utf-16-le", "utf-16-be"])
def test_byte_order_marks_and_utf16_text_read(tmp_path, encoding):
    text = "# ü\r\n" + SQUARE.replace("\n", "\r\n") + "usemtl Haut ü\r\nf 1 2 4 3\r\n"
    data = text.encode(encoding)
    if encoding == "utf-16-be":
        data = b"\xfe\xff" + data
    (tmp_path / "enc.obj").write_bytes(data)
    mesh = read_obj(tmp_path / "enc.obj")
    assert mesh.F.tolist() == [[0, 1, 3], [0, 3, 2]]
    assert mesh.parts.names == ("Haut ü",)


def test_a_material_library_name_with_spaces(tmp_path):
    from deftransfer.io import obj_surface

    (tmp_path / "my materials.mtl").write_text("newmtl skin\nKd 1 0 0\n")
    path = put(tmp_path / "m.obj", "mtllib my materials.mtl\n" + SQUARE + "usemtl skin\n"
               "f 1 2 4 3\n")
    assert obj_surface(read_obj(path)).material_libraries == (tmp_path / "my materials.mtl",)
    from deftransfer.io import with_materials_for

    (tmp_path / "out").mkdir()
    moved = with_materials_for(read_obj(path), tmp_path / "out")
    assert moved.extra.lines[0] == b"mtllib ../my materials.mtl"  # found from out/
    path = put(tmp_path / "two.obj", "mtllib a.mtl b.mtl\n" + SQUARE + "f 1 2 4 3\n")
    assert obj_surface(read_obj(path)).material_libraries == (tmp_path / "a.mtl",
                                                               tmp_path / "b.mtl")


def test_a_file_of_points_and_lines_says_what_it_holds(tmp_path):
    with pytest.raises(MeshError, match=r"curve\.obj: no faces \('f' lines\): it holds 4 "
                       r"vertices and 2 polylines \('l' lines\); deftransfer needs a surface"):
        read_obj(put(tmp_path / "curve.obj", SQUARE + "l 1 2\nl 3 4\n"))


# --------------------------------------------------------------------------------------
# Property-based: the OBJ round trip (hypothesis, derandomized)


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
# Fed mutated files, the readers raise the project's own errors only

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


# --------------------------------------------------------------------------------------
# Polygons and v/vt/vn corners through a transfer: read as their fan, written as they were


def tube_polygons(rings: int = 6, segments: int = 8):
    """A closed tube of quads with an n-gon cap at each end."""
    V, _ = cylinder(rings, segments)
    quads = [[r * segments + s, (r + 1) * segments + s, (r + 1) * segments + (s + 1) % segments,
              r * segments + (s + 1) % segments] for r in range(rings - 1) for s in range(segments)]
    bottom = list(range(segments))
    top = list(range((rings - 1) * segments, rings * segments))[::-1]
    return V, quads + [bottom, top]


def test_quads_and_ngons(tmp_path):
    """Polygon files transfer like their fan triangulation, and stay polygons."""
    V, polygons = tube_polygons()
    P = bend(V, 0.8)
    markers = [(0, 0), (4, 4), (40, 40), (44, 44)]
    poly_dir, tri_dir = tmp_path / "poly", tmp_path / "tri"
    (Rp,), messages = transfer_files(poly_dir, source=(V, polygons), target=(V, polygons),
                                     markers=markers, poses=[P])
    assert not messages
    F = read_obj(poly_dir / "src.obj").F
    assert len(F) == 5 * 8 * 2 + 2 * 6  # quads -> 2 triangles, octagons -> 6
    (Rt,), _ = transfer_files(tri_dir, source=(V, F), target=(V, F), markers=markers, poses=[P])
    np.testing.assert_allclose(Rp, Rt, rtol=0, atol=1e-12)
    assert rel_error(Rp, P) < 1e-9  # to itself: the pose comes back
    out = (poly_dir / "out" / "pose0.obj").read_text().splitlines()
    faces = [ln for ln in out if ln.startswith("f ")]
    assert faces == [ln for ln in (poly_dir / "tgt.obj").read_text().splitlines()
                     if ln.startswith("f ")]
    assert {len(f.split()) - 1 for f in faces} == {4, 8}


def test_vt_vn_and_negative_indices(tmp_path):
    """``v/vt/vn`` corners and negative indices read (and transfer) like plain ones."""
    Vs, Fs = icosphere(2)
    Vt = Vs * [1.0, 1.6, 0.7]
    P = bend(Vs, 0.8)
    markers = [(i, i) for i in MARKERS]
    (plain,), _ = transfer_files(tmp_path / "plain", source=(Vs, Fs), target=(Vt, Fs),
                                 markers=markers, poses=[P])
    fancy_src = obj_text(Vs, Fs, vt=True, vn=True, negative=True)
    fancy_tgt = obj_text(Vt, Fs, vt=True, vn=True, negative=True)
    assert re.search(r"^f -\d+/-\d+/-\d+ -\d+/-\d+/-\d+ ", fancy_src, re.M)
    (fancy,), messages = transfer_files(tmp_path / "fancy", source=(Vs, Fs), target=(Vt, Fs),
                                        markers=markers, poses=[P], source_text=fancy_src,
                                        target_text=fancy_tgt)
    np.testing.assert_array_equal(fancy, plain)
    assert not messages
    out = (tmp_path / "fancy" / "out" / "pose0.obj").read_text().splitlines()
    kept = [ln for ln in fancy_tgt.splitlines() if ln.startswith(("vt ", "f ", "usemtl"))]
    assert [ln for ln in out if ln.startswith(("vt ", "f ", "usemtl"))] == kept
    # The normals are recomputed for the new shape: unit length, pointing outward.
    mesh = read_obj(tmp_path / "fancy" / "out" / "pose0.obj")
    N = np.array([[float(x) for x in ln.split()[1:]] for ln in out if ln.startswith("vn ")])
    assert len(N) == len(Vt)
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1, atol=1e-6)
    outward = mesh.V - mesh.V.mean(0)
    assert (np.einsum("ij,ij->i", N, outward) > 0).mean() > 0.9

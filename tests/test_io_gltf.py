import json
import struct

import numpy as np
import pytest
from helpers import QUAD_OBJ, bend, parts_mesh, write_obj_text

from deftransfer.errors import PoseError
from deftransfer.io import PoseSet, glb_bytes, glb_poses, read_obj


def glb_json(data: bytes) -> dict:
    size, _ = struct.unpack_from("<II", data, 12)
    return json.loads(data[20 : 20 + size])


def accessor_of(data: bytes, index: int) -> np.ndarray:
    """Accessor ``index`` of the glb ``data``, as the reader reads it."""
    from pathlib import Path

    from deftransfer.io.gltf import GltfAsset, accessor, glb_chunks

    doc, binary = glb_chunks(data, Path("x.glb"))
    return accessor(GltfAsset(path=Path("x.glb"), doc=doc, buffers=(binary,), sha256="",
                              binary=True), index)


def with_json(data: bytes, doc: dict) -> bytes:
    """The glb ``data`` with its JSON chunk replaced by ``doc``."""
    size, _ = struct.unpack_from("<II", data, 12)
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    rest = data[20 + size :]
    return b"glTF" + struct.pack("<III", 2, 20 + len(text) + len(rest), len(text)) + \
        data[16:20] + text + rest


@pytest.fixture
def sphere_poses(tmp_path, sphere):
    V, F = sphere
    mesh = read_obj(write_obj_text(tmp_path / "ball.obj", V, F))
    return PoseSet(mesh=mesh, V_poses=np.stack([bend(V, a) for a in (0.3, -0.5, 1.0)]),
                   names=("bend", "back", "far"), fps=24)


@pytest.fixture
def cube(tmp_path):
    """A cube with quads, UV and normal seams and a material (Kd 0.2 0.4 0.6, d 0.5)."""
    (tmp_path / "cube.mtl").write_text("newmtl skin\nKd 0.2 0.4 0.6\nd 0.5\n")
    path = tmp_path / "cube.obj"
    path.write_text(QUAD_OBJ)
    return read_obj(path)


def test_round_trip_gives_the_poses_names_and_order(tmp_path, sphere_poses):
    path = tmp_path / "ball.glb"
    path.write_bytes(glb_bytes(sphere_poses))
    names, V = glb_poses(path, sphere_poses.mesh)
    assert names == ["bend", "back", "far"]
    np.testing.assert_allclose(V, sphere_poses.V_poses, rtol=0, atol=4e-7)


def test_deltas_of_vertices_at_rest_are_left_out(tmp_path, sphere_poses):
    import dataclasses

    V = sphere_poses.V_poses.copy()
    rest = sphere_poses.mesh.V[:, 1] < 0.2  # most of the sphere stays where it is
    V[:, rest] = sphere_poses.mesh.V[rest]
    V[1] = sphere_poses.mesh.V  # and one pose is the rest shape itself
    poses = dataclasses.replace(sphere_poses, V_poses=V)
    data = glb_bytes(poses)
    targets = glb_json(data)["meshes"][0]["primitives"][0]["targets"]
    accessors = glb_json(data)["accessors"]
    position = [accessors[t["POSITION"]] for t in targets]
    assert position[0]["sparse"]["count"] == int((~rest).sum())
    assert "sparse" not in position[1] and "bufferView" not in position[1]  # all zeros
    assert len(data) < len(glb_bytes(sphere_poses))
    (tmp_path / "s.glb").write_bytes(data)
    _, back = glb_poses(tmp_path / "s.glb", poses.mesh)
    np.testing.assert_allclose(back, V, rtol=0, atol=4e-7)


def test_seams_are_split_and_read_back_in_obj_order(tmp_path, cube):
    V_poses = np.stack([cube.V * [1, 2, 1], cube.V + [0, 0, 1]])
    data = glb_bytes(PoseSet(mesh=cube, V_poses=V_poses, names=("tall", "up")))
    doc = glb_json(data)
    prim = doc["meshes"][0]["primitives"][0]
    # Every cube corner has its own face normal: 6 faces x 4 corners glTF vertices.
    assert doc["accessors"][prim["attributes"]["POSITION"]]["count"] == 24
    assert doc["accessors"][prim["attributes"]["TEXCOORD_0"]]["count"] == 24
    (tmp_path / "c.glb").write_bytes(data)
    names, V = glb_poses(tmp_path / "c.glb", cube)
    np.testing.assert_allclose(V, V_poses, rtol=0, atol=1e-6)


def test_materials_get_the_mtl_base_colour(cube):
    doc = glb_json(glb_bytes(PoseSet(mesh=cube, V_poses=cube.V[None], names=("rest",))))
    (material,) = doc["materials"]
    assert material["name"] == "skin" and material["alphaMode"] == "BLEND"
    assert material["pbrMetallicRoughness"]["baseColorFactor"] == [0.2, 0.4, 0.6, 0.5]
    assert all(p["material"] == 0 for p in doc["meshes"][0]["primitives"])


def test_missing_material_library_warns_and_uses_a_default(tmp_path, cube):
    from deftransfer.errors import DeftransferWarning

    (tmp_path / "cube.mtl").unlink()
    with pytest.warns(DeftransferWarning, match=r"cube\.mtl: material library not found"):
        doc = glb_json(glb_bytes(PoseSet(mesh=cube, V_poses=cube.V[None], names=("rest",))))
    assert doc["materials"][0]["pbrMetallicRoughness"]["baseColorFactor"] == [0.8] * 3 + [1]


def test_normal_deltas_give_the_poses_unit_normals(tmp_path, sphere_poses):
    data = glb_bytes(sphere_poses)
    prim = glb_json(data)["meshes"][0]["primitives"][0]
    N0 = accessor_of(data, prim["attributes"]["NORMAL"])
    np.testing.assert_allclose(np.linalg.norm(N0, axis=1), 1, atol=1e-6)
    V = sphere_poses.V_poses[2]
    N = N0 + accessor_of(data, prim["targets"][2]["NORMAL"])
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1, atol=1e-6)
    # The sphere's normals point away from its centre; bent, still outward overall.
    assert (np.einsum("ij,ij->i", N, V - V.mean(0)) > 0).mean() > 0.9


def test_normals_without_vn_are_the_vertex_normals(tmp_path, sphere, rng):
    from deftransfer.geometry import vertex_normals
    from deftransfer.io import mesh_from_arrays
    V, F = sphere
    V = V + 0.05 * rng.standard_normal(V.shape)
    mesh = mesh_from_arrays(V, F)  # no vn, no UVs: one glTF vertex per vertex, in order
    data = glb_bytes(PoseSet(mesh=mesh, V_poses=V[None], names=("a",)))
    N = accessor_of(data, glb_json(data)["meshes"][0]["primitives"][0]["attributes"]["NORMAL"])
    np.testing.assert_array_equal(N, vertex_normals(V, F).astype(np.float32))


def test_a_sequence_gets_a_step_animation_and_shapes_none(sphere_poses):
    import dataclasses

    data = glb_bytes(sphere_poses)
    doc = glb_json(data)
    (anim,) = doc["animations"]
    sampler = anim["samplers"][0]
    assert sampler["interpolation"] == "STEP"
    assert anim["channels"][0]["target"] == {"node": 0, "path": "weights"}
    times = accessor_of(data, sampler["input"])[:, 0]
    np.testing.assert_allclose(times, np.arange(3) / 24, rtol=1e-7)
    weights = accessor_of(data, sampler["output"]).reshape(3, 3)
    np.testing.assert_array_equal(weights, np.eye(3))  # pose i alone from frame i on
    shapes = glb_json(glb_bytes(dataclasses.replace(sphere_poses, fps=None)))
    assert "animations" not in shapes
    assert shapes["meshes"][0]["extras"]["targetNames"] == ["bend", "back", "far"]


def test_a_glb_without_vertex_ids_is_matched_by_position(tmp_path, cube):
    """As exported by Blender: no _OBJ_VERTEX attribute, so rest positions decide."""
    V_poses = np.stack([cube.V * 3])
    data = glb_bytes(PoseSet(mesh=cube, V_poses=V_poses, names=("big",)))
    doc = glb_json(data)
    for prim in doc["meshes"][0]["primitives"]:
        del prim["attributes"]["_OBJ_VERTEX"]
    (tmp_path / "b.glb").write_bytes(with_json(data, doc))
    names, V = glb_poses(tmp_path / "b.glb", cube)
    np.testing.assert_allclose(V, V_poses, rtol=0, atol=1e-6)


def test_bad_glb_files(tmp_path, sphere_poses, cube):
    mesh = sphere_poses.mesh
    (tmp_path / "text.glb").write_text("not a glb")
    with pytest.raises(PoseError, match=r"text\.glb: not a binary glTF file"):
        glb_poses(tmp_path / "text.glb", mesh)
    data = glb_bytes(sphere_poses)
    (tmp_path / "cut.glb").write_bytes(data[: len(data) // 2])
    with pytest.raises(PoseError, match=r"cut\.glb: truncated or damaged glb"):
        glb_poses(tmp_path / "cut.glb", mesh)
    doc = glb_json(data)
    for prim in doc["meshes"][0]["primitives"]:
        del prim["targets"]
    (tmp_path / "rest.glb").write_bytes(with_json(data, doc))
    with pytest.raises(PoseError, match=r"rest\.glb: has no mesh with morph targets"):
        glb_poses(tmp_path / "rest.glb", mesh)
    doc = glb_json(data)
    doc["meshes"][0]["primitives"][0]["targets"] = [7] * 3
    (tmp_path / "odd.glb").write_bytes(with_json(data, doc))
    with pytest.raises(PoseError, match=r"odd\.glb: mesh 0 is malformed \(TypeError"):
        glb_poses(tmp_path / "odd.glb", mesh)
    (tmp_path / "cube.glb").write_bytes(glb_bytes(PoseSet(mesh=cube, V_poses=cube.V[None],
                                                          names=("r",))))
    with pytest.raises(PoseError, match=r"cube\.glb: its rest mesh does not match the source "
                       r"reference \(ball\.obj\) \(24 of 24 glb vertices are not at a "
                       r"reference vertex, 154 of 162 reference vertices have no glb vertex; "
                       r"compared the glb's positions in its scene frame"):
        glb_poses(tmp_path / "cube.glb", mesh)


def test_sparse_and_strided_accessors_are_read(tmp_path):
    """Newer Blender exporters write shape keys as sparse accessors; strides are allowed."""
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    ref = read_obj(write_obj_text(tmp_path / "tet.obj", V, F))
    # Positions interleaved with a padding float (stride 16); vertex 3 moves by (0, 0, 2).
    interleaved = np.hstack([V, np.zeros((4, 1))]).astype("<f4").tobytes()
    indices = np.array([3], "<u4").tobytes()
    values = np.array([[0, 0, 2]], "<f4").tobytes()
    tris = F.astype("<u4").tobytes()
    binary = interleaved + indices + values + tris
    views = [{"buffer": 0, "byteOffset": 0, "byteLength": 64, "byteStride": 16},
             {"buffer": 0, "byteOffset": 64, "byteLength": 4},
             {"buffer": 0, "byteOffset": 68, "byteLength": 12},
             {"buffer": 0, "byteOffset": 80, "byteLength": 48}]
    accessors = [
        {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3"},
        {"componentType": 5126, "count": 4, "type": "VEC3", "sparse": {
            "count": 1, "indices": {"bufferView": 1, "componentType": 5125},
            "values": {"bufferView": 2}}},
        {"bufferView": 3, "componentType": 5125, "count": 12, "type": "SCALAR"},
    ]
    doc = {"asset": {"version": "2.0"}, "buffers": [{"byteLength": len(binary)}],
           "bufferViews": views, "accessors": accessors,
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 2,
                                       "targets": [{"POSITION": 1}]}],
                       "extras": {"targetNames": ["stretch"]}}]}
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    data = (b"glTF" + struct.pack("<II", 2, 28 + len(text) + len(binary))
            + struct.pack("<II", len(text), 0x4E4F534A) + text
            + struct.pack("<II", len(binary), 0x004E4942) + binary)
    (tmp_path / "sparse.glb").write_bytes(data)
    names, poses = glb_poses(tmp_path / "sparse.glb", ref)
    assert names == ["stretch"]
    np.testing.assert_allclose(poses[0], V + np.array([[0, 0, 0]] * 3 + [[0, 0, 2]]))


def test_damaged_glb_raises_pose_errors_only(tmp_path, sphere_poses):
    """Bytes flipped or cut anywhere, JSON included: the poses, or a PoseError."""
    rng = np.random.default_rng(5)
    data = glb_bytes(sphere_poses)
    json_end = 20 + struct.unpack_from("<I", data, 12)[0]
    outcomes = set()
    for trial in range(300):
        bad = bytearray(data)
        if trial % 2:
            at = int(rng.integers(0, json_end + 200))  # the header, the JSON, the first arrays
            bad[at] = int(rng.integers(0, 256))
        else:
            bad = bad[: int(rng.integers(0, len(bad)))]
        (tmp_path / "bad.glb").write_bytes(bytes(bad))
        try:
            names, V = glb_poses(tmp_path / "bad.glb", sphere_poses.mesh)
        except PoseError:
            outcomes.add("refused")
            continue
        outcomes.add("read")
        assert V.shape == (len(names), 162, 3)
    assert outcomes == {"refused", "read"}  # both kinds of damage were met


def test_the_streamed_glb_is_the_same_whatever_the_chunk_and_its_scratch_goes(
        tmp_path, cube):
    """Sequence and shapes, with materials, seams and a pose partly at rest (sparse)."""
    from deftransfer.io.gltf import glb_sink
    from deftransfer.io.sinks import written_files
    from deftransfer.output import Staging

    V = np.stack([cube.V * s for s in (1.0, 1.5, 0.5, 2.0, 1.2)])
    V[2, :4] = cube.V[:4]
    for fps in (24.0, None):
        poses = PoseSet(mesh=cube, V_poses=V, names=tuple("abcde"), name="c", fps=fps)
        files = {chunk: dict(written_files(glb_sink, poses, chunk)) for chunk in (1, 3, 64)}
        assert files[1] == files[3] == files[64] and list(files[1]) == ["c.glb"]
        assert glb_json(files[1]["c.glb"])["meshes"][0]["extras"]["targetNames"] == list("abcde")
    with Staging() as stage:  # on disk: the binary chunk goes to a scratch file first
        sink = glb_sink(lambda name: stage.open(tmp_path / "out" / name), poses.header)
        sink.write(V[:2], ("a", "b"), ("", ""))
        sink.write(V[2:], ("c", "d", "e"), ("", "", ""))
        assert sink.close() == [("c.glb", len(files[1]["c.glb"]))]
        stage.commit()
    assert (tmp_path / "out" / "c.glb").read_bytes() == files[1]["c.glb"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["c.glb"]

# --------------------------------------------------------------------------------------
# glb as a mesh: node transforms, welding, several meshes, results in the target's glb


def placed(data: bytes, nodes: list[dict], roots: list[int], *, ids: bool = True) -> bytes:
    """The glb ``data`` (one mesh) with its scene's ``nodes`` replaced (and, without
    ``ids``, no _OBJ_VERTEX attribute: as a glTF exporter writes it)."""
    doc = glb_json(data)
    doc["nodes"], doc["scenes"] = nodes, [{"nodes": roots}]
    doc.pop("animations", None)
    if not ids:
        for prim in doc["meshes"][0]["primitives"]:
            del prim["attributes"]["_OBJ_VERTEX"]
    return with_json(data, doc)


def trs(rng, mesh=None) -> tuple[dict, np.ndarray]:
    """A node with a random translation, rotation and scale, and its matrix (by scipy)."""
    from scipy.spatial.transform import Rotation

    q = Rotation.random(random_state=int(rng.integers(1 << 30)))
    t, s = rng.standard_normal(3), rng.uniform(0.5, 2, 3)
    M = np.eye(4)
    M[:3, :3] = q.as_matrix() @ np.diag(s)
    M[:3, 3] = t
    node = {"translation": t.tolist(), "rotation": q.as_quat().tolist(), "scale": s.tolist()}
    return ({**node, "mesh": mesh} if mesh is not None else node), M


def affine(M: np.ndarray, X: np.ndarray) -> np.ndarray:
    return X @ M[:3, :3].T + M[:3, 3]


def test_node_transforms_compose_down_the_hierarchy(tmp_path, rng, sphere_poses):
    """A TRS parent, a matrix child holding the mesh: mesh and poses are read in the
    scene frame (parent @ child), rest and morph targets alike."""
    from deftransfer.io import read_glb

    parent, P = trs(rng)
    _, C = trs(rng)
    child = {"matrix": C.T.ravel().tolist(), "mesh": 0}  # glTF stores it column-major
    data = placed(glb_bytes(sphere_poses), [{**parent, "children": [1]}, child], [0])
    (tmp_path / "placed.glb").write_bytes(data)
    mesh = read_glb(tmp_path / "placed.glb")
    V0 = sphere_poses.mesh.V.astype(np.float32).astype(float)
    np.testing.assert_allclose(mesh.V, affine(P @ C, V0), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(mesh.F, sphere_poses.mesh.F)
    names, V = glb_poses(tmp_path / "placed.glb", mesh)
    assert names == ["bend", "back", "far"]
    np.testing.assert_allclose(V, affine(P @ C, sphere_poses.V_poses), rtol=0, atol=2e-6)


def test_an_exported_glb_is_welded_at_its_seams(tmp_path, cube):
    """Without _OBJ_VERTEX the 24 split corners of the cube are its 8 vertices again, in
    order of first appearance, with the cube's triangles; with it, the OBJ's order."""
    from deftransfer.io import read_glb

    data = glb_bytes(PoseSet(mesh=cube, V_poses=cube.V[None] * 2, names=("big",)))
    (tmp_path / "ids.glb").write_bytes(data)
    (tmp_path / "bare.glb").write_bytes(placed(data, [{"mesh": 0}], [0], ids=False))
    for name in ("ids.glb", "bare.glb"):
        mesh = read_glb(tmp_path / name)
        assert mesh.V.shape == (8, 3)
        np.testing.assert_array_equal(mesh.V, cube.V)  # the cube's order here
        np.testing.assert_array_equal(np.sort(mesh.F, 1), np.sort(cube.F, 1))


def test_coincident_vertices_that_morph_apart_stay_apart(tmp_path, rng):
    """Two triangles touching at a corner that one pose pulls apart: welded by rest
    position and morph deltas, they keep 6 vertices (rest position alone would give 5)."""
    from deftransfer.io import mesh_from_arrays, read_glb

    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0], [-1, 0, 0], [0, -1, 0.]])
    F = np.array([[0, 1, 2], [3, 4, 5]])
    pose = V.copy()
    pose[3] += [0, 0, 0.5]
    data = glb_bytes(PoseSet(mesh=mesh_from_arrays(V, F), V_poses=pose[None], names=("a",)))
    (tmp_path / "two.glb").write_bytes(placed(data, [{"mesh": 0}], [0], ids=False))
    mesh = read_glb(tmp_path / "two.glb")
    np.testing.assert_array_equal(mesh.V, V)
    _, back = glb_poses(tmp_path / "two.glb", mesh)
    np.testing.assert_allclose(back[0], pose, atol=1e-7)


def test_a_mismatch_names_the_frames_compared_and_the_likely_cause(tmp_path, rng,
                                                                   sphere_poses):
    node, _ = trs(rng, mesh=0)
    (tmp_path / "moved.glb").write_bytes(placed(glb_bytes(sphere_poses), [node], [0],
                                                ids=False))
    with pytest.raises(PoseError, match=r"moved\.glb: its rest mesh does not match the source "
                       r"reference \(ball\.obj\) .*compared the glb's positions in its scene "
                       r"frame, node transforms applied, with the reference file's\); they "
                       r"match without the node transforms"):
        glb_poses(tmp_path / "moved.glb", sphere_poses.mesh)
    # glTF's y-up frame against a reference written z-up (Blender's OBJ export, Up: Z).
    import dataclasses

    V = sphere_poses.mesh.V
    z_up = dataclasses.replace(sphere_poses.mesh, V=np.stack([V[:, 0], -V[:, 2], V[:, 1]], 1))
    (tmp_path / "yup.glb").write_bytes(placed(glb_bytes(sphere_poses), [{"mesh": 0}], [0],
                                              ids=False))
    with pytest.raises(PoseError, match=r"they match after glTF's Y-up to Z-up turn"):
        glb_poses(tmp_path / "yup.glb", z_up)
    # A glb exported Z-up (Blender: +Y Up off) against a Y-up reference.
    def blender(X):
        return np.stack([X[..., 0], -X[..., 2], X[..., 1]], -1)

    # (Moved off centre: the icosphere is symmetric under the half turn between the two.)
    from deftransfer.io import mesh_from_arrays

    off = sphere_poses.V_poses + [0, 0.5, 0.2]
    turned = PoseSet(mesh=mesh_from_arrays(blender(V + [0, 0.5, 0.2]), sphere_poses.mesh.F),
                     V_poses=blender(off), names=("a", "b", "c"))
    (tmp_path / "zup.glb").write_bytes(placed(glb_bytes(turned), [{"mesh": 0}], [0],
                                              ids=False))
    with pytest.raises(PoseError, match=r"after a Z-up to Y-up turn \(x, z, -y\): the glb was "
                       r"written Z-up; export it with \+Y Up"):
        glb_poses(tmp_path / "zup.glb", mesh_from_arrays(V + [0, 0.5, 0.2],
                                                        sphere_poses.mesh.F))


def test_of_several_meshes_the_ones_with_morph_targets_are_read(tmp_path, sphere_poses):
    """Two mesh nodes: the morphing one is the mesh and the poses; two static ones are
    one mesh of two parts, named after their meshes."""
    from deftransfer.io import read_glb

    data = glb_bytes(sphere_poses)
    doc = glb_json(data)
    doc["meshes"].append({"name": "prop", "primitives": [
        {"attributes": dict(doc["meshes"][0]["primitives"][0]["attributes"]),
         "indices": doc["meshes"][0]["primitives"][0]["indices"]}]})
    doc["nodes"] = [{"mesh": 1, "translation": [5, 0, 0]}, {"mesh": 0}]
    doc["scenes"] = [{"nodes": [0, 1]}]
    (tmp_path / "two.glb").write_bytes(with_json(data, doc))
    np.testing.assert_array_equal(read_glb(tmp_path / "two.glb").F, sphere_poses.mesh.F)
    assert glb_poses(tmp_path / "two.glb", sphere_poses.mesh)[0] == ["bend", "back", "far"]
    for prim in doc["meshes"][0]["primitives"]:
        del prim["targets"]
    (tmp_path / "static.glb").write_bytes(with_json(data, doc))
    mesh = read_glb(tmp_path / "static.glb")
    n = len(sphere_poses.mesh.V)
    assert mesh.parts.names == ("prop", "ball") and mesh.parts.kind == "mesh"
    np.testing.assert_array_equal(mesh.V[:n], sphere_poses.mesh.V.astype(np.float32) + [5, 0, 0])
    np.testing.assert_array_equal(mesh.F, np.vstack([sphere_poses.mesh.F,
                                                     sphere_poses.mesh.F + n]))


def test_a_result_for_a_glb_target_keeps_its_structure(tmp_path, rng, cube):
    """Nodes, transforms, materials and UVs of the target's glb are kept; the poses are
    its morph targets, in the node's local frame, read back in the scene frame."""
    from deftransfer.io import read_glb
    from deftransfer.io.gltf import glb_files

    parent, P = trs(rng)
    child, C = trs(rng, mesh=0)
    source = glb_bytes(PoseSet(mesh=cube, V_poses=cube.V[None] + 1, names=("own",), fps=None))
    (tmp_path / "tgt.glb").write_bytes(placed(source, [{**parent, "children": [1]}, child],
                                              [0], ids=False))
    target = read_glb(tmp_path / "tgt.glb")
    V_poses = np.stack([target.V * 1.5, target.V + [0, 0, 2]])
    (name, data), = glb_files(PoseSet(mesh=target, V_poses=V_poses, names=("wide", "up"),
                                      fps=12))
    assert name == "poses.glb"
    before, after = glb_json((tmp_path / "tgt.glb").read_bytes()), glb_json(data)
    assert after["nodes"] == before["nodes"] and after["materials"] == before["materials"]
    prim_b, prim_a = before["meshes"][0]["primitives"][0], after["meshes"][0]["primitives"][0]
    assert prim_a["attributes"]["TEXCOORD_0"] == prim_b["attributes"]["TEXCOORD_0"]
    assert after["meshes"][0]["extras"]["targetNames"] == ["wide", "up"]
    assert after["animations"][0]["channels"][0]["target"] == {"node": 1, "path": "weights"}
    (tmp_path / "out.glb").write_bytes(data)
    names, back = glb_poses(tmp_path / "out.glb", target)
    assert names == ["wide", "up"]
    np.testing.assert_allclose(back, V_poses, rtol=0, atol=1e-5)
    np.testing.assert_allclose(read_glb(tmp_path / "out.glb").V, target.V, rtol=0, atol=0)


def test_a_mirroring_node_turns_the_triangles_to_face_out(tmp_path, sphere_poses):
    from deftransfer.geometry import face_normals
    from deftransfer.io import read_glb

    data = placed(glb_bytes(sphere_poses), [{"mesh": 0, "scale": [-1, 1, 1]}], [0])
    (tmp_path / "mirror.glb").write_bytes(data)
    mesh = read_glb(tmp_path / "mirror.glb")
    np.testing.assert_array_equal(mesh.F, sphere_poses.mesh.F[:, [0, 2, 1]])
    outward = np.einsum("ij,ij->i", face_normals(mesh.V, mesh.F), mesh.V[mesh.F].mean(1))
    assert (outward > 0).all()  # the sphere's faces point away from its centre


def test_a_glb_target_is_reread_only_while_unchanged(tmp_path, sphere_poses):
    from deftransfer.io import read_glb, reread_glb

    (tmp_path / "t.glb").write_bytes(glb_bytes(sphere_poses))
    mesh = read_glb(tmp_path / "t.glb")
    again = reread_glb(tmp_path / "t.glb", V=mesh.V, F=mesh.F, sha256=mesh.sha256, layout={})
    assert again.sha256 == mesh.sha256 and again.faces_digest == mesh.faces_digest
    (tmp_path / "t.glb").write_bytes(glb_bytes(sphere_poses) + b"\0" * 4)
    assert reread_glb(tmp_path / "t.glb", V=mesh.V, F=mesh.F, sha256=mesh.sha256,
                      layout={}) is None


def test_a_glb_target_with_external_buffers_is_refused_for_results(tmp_path, sphere_poses):
    from deftransfer.errors import MeshError
    from deftransfer.io import read_glb
    from deftransfer.io.gltf import glb_template

    doc = glb_json(glb_bytes(sphere_poses))
    doc["buffers"].append({"uri": "more.bin", "byteLength": 4})
    (tmp_path / "more.bin").write_bytes(b"\0" * 4)
    (tmp_path / "ext.glb").write_bytes(with_json(glb_bytes(sphere_poses), doc))
    with pytest.raises(MeshError, match=r"ext\.glb: keeps data in other files \(buffer URIs\); "
                       r"export it as one glb"):
        glb_template(read_glb(tmp_path / "ext.glb"))


def test_a_mesh_of_parts_gets_a_primitive_per_material(tmp_path, sphere):
    mesh = parts_mesh(sphere)
    data = glb_bytes(PoseSet(mesh=mesh, V_poses=mesh.V[None] * 2, names=("big",)))
    doc = glb_json(data)
    assert [m["name"] for m in doc["materials"]] == ["metal", "glass"]
    assert [p["material"] for p in doc["meshes"][0]["primitives"]] == [0, 1]
    (tmp_path / "parts.glb").write_bytes(data)
    np.testing.assert_allclose(glb_poses(tmp_path / "parts.glb", mesh)[1][0], mesh.V * 2,
                               atol=1e-6)

"""glTF files from the wild, each made here from JSON and buffers: .gltf with its .bin
files and data: URIs, extensions (quantization, Draco, meshopt, unknown ones), scenes of
several meshes as parts, skins, and the damage each gets a one-line error for."""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from helpers import icosphere

from deftransfer.errors import DeftransferWarning, MeshError, PoseError
from deftransfer.io import glb_poses, read_glb, read_mesh


class Gltf:
    """A glTF document built up from arrays, written as a glb, a .gltf with a .bin
    file, or a .gltf with a data: URI."""

    def __init__(self) -> None:
        self.doc: dict = {"asset": {"version": "2.0"}, "buffers": [{"byteLength": 0}],
                          "bufferViews": [], "accessors": [], "meshes": [], "nodes": [],
                          "scenes": [{"nodes": []}], "scene": 0}
        self.bin = bytearray()

    def view(self, data: bytes, **entry) -> int:
        self.bin += b"\0" * (-len(self.bin) % 4)
        self.doc["bufferViews"].append({"buffer": 0, "byteOffset": len(self.bin),
                                        "byteLength": len(data), **entry})
        self.bin += data
        self.doc["buffers"][0]["byteLength"] = len(self.bin)
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, X, kind: str, dtype: str = "<f4", **entry) -> int:
        X = np.ascontiguousarray(X, dtype)
        component = {"i1": 5120, "u1": 5121, "<i2": 5122, "<u2": 5123, "<u4": 5125,
                     "<f4": 5126}[dtype]
        acc = {"bufferView": self.view(X.tobytes()), "componentType": component,
               "count": len(X), "type": kind, **entry}
        if kind == "VEC3":
            acc["min"], acc["max"] = X.min(0).tolist(), X.max(0).tolist()
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def mesh(self, V, F, *, name: str | None = None, node: dict | None = None,
             material: int | None = None, position: int | None = None, **prim) -> int:
        """A mesh of one primitive and its node (a scene root); returns the node."""
        if position is None:
            position = self.accessor(V, "VEC3")
        primitive = {"attributes": {"POSITION": position},
                     "indices": self.accessor(np.ravel(F), "SCALAR", "<u4"), **prim}
        if material is not None:
            primitive["material"] = material
        self.doc["meshes"].append({"primitives": [primitive], **({"name": name} if name else {})})
        self.doc["nodes"].append({"mesh": len(self.doc["meshes"]) - 1, **(node or {})})
        self.doc["scenes"][0]["nodes"].append(len(self.doc["nodes"]) - 1)
        return len(self.doc["nodes"]) - 1

    def glb(self, path: Path) -> Path:
        text = json.dumps(self.doc).encode()
        text += b" " * (-len(text) % 4)
        data = bytes(self.bin) + b"\0" * (-len(self.bin) % 4)
        path.write_bytes(b"glTF" + struct.pack("<II", 2, 28 + len(text) + len(data))
                         + struct.pack("<II", len(text), 0x4E4F534A) + text
                         + struct.pack("<II", len(data), 0x004E4942) + data)
        return path

    def gltf(self, path: Path, bin_name: str | None = "scene.bin", uri: str | None = None) -> Path:
        """``path`` (.gltf) with the buffer in ``bin_name`` beside it (named ``uri`` in
        the document), or in a data: URI when ``bin_name`` is None."""
        doc = json.loads(json.dumps(self.doc))
        if bin_name is None:
            doc["buffers"][0]["uri"] = ("data:application/octet-stream;base64,"
                                        + base64.b64encode(bytes(self.bin)).decode())
        else:
            (path.parent / bin_name).write_bytes(bytes(self.bin))
            doc["buffers"][0]["uri"] = uri or bin_name
        path.write_text(json.dumps(doc))
        return path


SPHERE = icosphere(1)


def sphere_gltf(**node) -> Gltf:
    g = Gltf()
    g.mesh(*SPHERE, name="ball", node=node)
    return g


def f32(V) -> np.ndarray:
    return np.asarray(V, np.float32).astype(np.float64)


# --------------------------------------------------------------------------------------
# .gltf read like .glb


@pytest.mark.parametrize("bin_name, uri", [("scene.bin", None), ("my mesh.bin", "my%20mesh.bin"),
                                           ("sub/ü x.bin", "sub/%C3%BC%20x.bin"), (None, None)])
def test_a_gltf_reads_as_its_glb_does(tmp_path, bin_name, uri):
    """External .bin (relative, percent-encoded, with spaces, in a subfolder) or a data
    URI; an image the file names is never read."""
    g = sphere_gltf(translation=[1, 2, 3])
    g.doc["images"] = [{"uri": "textures/missing.png"}]
    if bin_name and "/" in bin_name:
        (tmp_path / "sub").mkdir()
    mesh = read_mesh(g.gltf(tmp_path / "ball.gltf", bin_name, uri))
    glb = read_glb(g.glb(tmp_path / "ball.glb"))
    np.testing.assert_array_equal(mesh.V, glb.V)
    np.testing.assert_array_equal(mesh.F, glb.F)
    np.testing.assert_array_equal(mesh.V, f32(SPHERE[0]) + [1, 2, 3])


def test_a_gltf_with_morph_targets_gives_poses(tmp_path):
    """Morph targets as poses, and a sparse one, from a .gltf as from a .glb."""
    V, F = SPHERE
    g = Gltf()
    dV = np.zeros_like(V)
    dV[:, 1] = V[:, 1] ** 2
    moved = np.flatnonzero(V[:, 0] > 0.5)
    g.doc["accessors"].append({"componentType": 5126, "count": len(V), "type": "VEC3",
                               "sparse": {"count": len(moved), "indices": {
                                   "bufferView": g.view(moved.astype("<u4").tobytes()),
                                   "componentType": 5125},
                                   "values": {"bufferView": g.view(
                                       np.full((len(moved), 3), 0.5, "<f4").tobytes())}}})
    sparse = len(g.doc["accessors"]) - 1
    g.mesh(V, F, targets=[{"POSITION": g.accessor(dV, "VEC3")}, {"POSITION": sparse}])
    g.doc["meshes"][0]["extras"] = {"targetNames": ["up", "right"]}
    path = g.gltf(tmp_path / "m.gltf")
    reference = read_mesh(path)
    names, poses = glb_poses(path, reference)
    assert names == ["up", "right"]
    np.testing.assert_allclose(poses[0], reference.V + f32(dV), atol=1e-7)
    expected = reference.V.copy()
    expected[moved] += 0.5
    np.testing.assert_allclose(poses[1], expected, atol=1e-7)


@pytest.mark.parametrize("uri, why", [
    ("../outside.bin", "leaves the asset's folder"),
    ("sub/../../outside.bin", "leaves the asset's folder"),
    ("/etc/passwd", "is a URL or an absolute path"),
    ("https://example.com/scene.bin", "is a URL or an absolute path"),
    ("file:///tmp/scene.bin", "is a URL or an absolute path"),
])
def test_a_uri_outside_the_asset_folder_is_refused_by_name(tmp_path, uri, why):
    folder = tmp_path / "asset"
    folder.mkdir()
    (tmp_path / "outside.bin").write_bytes(bytes(sphere_gltf().bin))
    path = sphere_gltf().gltf(folder / "m.gltf", "scene.bin", uri)
    with pytest.raises(MeshError, match=rf"m\.gltf: buffer 0's URI '{uri}' {why}"):
        read_mesh(path)
    g = sphere_gltf()
    g.doc["images"] = [{"uri": uri}]
    with pytest.raises(MeshError, match=rf"image 0's URI '{uri}' {why}"):
        read_mesh(g.gltf(folder / "i.gltf"))


def test_damaged_buffers_get_one_line_errors_naming_the_fix(tmp_path):
    g = sphere_gltf()
    path = g.gltf(tmp_path / "m.gltf")
    (tmp_path / "scene.bin").unlink()
    with pytest.raises(MeshError, match=r"m\.gltf: buffer 0's file 'scene.bin' is missing "
                       r"\(looked for .*scene\.bin\); copy it beside the asset"):
        read_mesh(path)
    (tmp_path / "scene.bin").write_bytes(bytes(g.bin[:100]))
    with pytest.raises(MeshError, match=r"buffer 0 holds 100 bytes in its file 'scene.bin', "
                       r"its byteLength says \d+: the data is truncated"):
        read_mesh(path)
    g.doc["bufferViews"][1]["byteLength"] += 8  # the indices' view overflows the buffer
    with pytest.raises(MeshError, match=r"accessor 1 cannot be read \(bufferView 1 ends at "
                       r"byte 1472, its buffer 0 holds 1464\)"):
        read_mesh(g.gltf(tmp_path / "long.gltf"))
    g = sphere_gltf()
    g.doc["accessors"][0]["count"] += 1  # more elements than its view holds
    with pytest.raises(MeshError, match=r"accessor 0 cannot be read \(its 43 VEC3 elements "
                       r"take 516 bytes of its bufferView 0, which holds 504\)"):
        read_mesh(g.glb(tmp_path / "over.glb"))
    (tmp_path / "cut.glb").write_bytes(sphere_gltf().glb(tmp_path / "x.glb").read_bytes()[:-40])
    with pytest.raises(MeshError, match=r"cut\.glb: truncated or damaged glb"):
        read_mesh(tmp_path / "cut.glb")


def test_bad_geometry_is_refused_saying_what_it_holds(tmp_path):
    V, F = SPHERE
    g = Gltf()
    g.mesh(V, F + [0, 0, 1])  # one index past the last vertex
    with pytest.raises(MeshError, match=r"mesh 0 is malformed \(ValueError: primitive 0's "
                       r"indices use vertex 42, it has 42\)"):
        read_mesh(g.glb(tmp_path / "range.glb"))
    bad = V.copy()
    bad[3, 1] = np.nan
    g = Gltf()
    g.mesh(bad, F, name="head")
    with pytest.raises(MeshError, match=r"mesh 0 \('head'\) has coordinates that are not "
                       r"finite \(NaN or infinite\)"):
        read_mesh(g.glb(tmp_path / "nan.glb"))
    g = sphere_gltf()
    g.doc["meshes"][0]["primitives"][0]["mode"] = 1  # lines
    with pytest.raises(MeshError, match=r"points\.glb: its mesh has no triangles \(only "
                       r"points or lines\)"):
        read_mesh(g.glb(tmp_path / "points.glb"))
    g = sphere_gltf(scale=[0, 0, 0])
    with pytest.raises(MeshError, match=r"flat\.glb: its mesh reads as collapsed"):
        read_mesh(g.glb(tmp_path / "flat.glb"))


# --------------------------------------------------------------------------------------
# Extensions


def test_an_unknown_required_extension_is_refused_by_name(tmp_path):
    g = sphere_gltf()
    g.doc["extensionsRequired"] = g.doc["extensionsUsed"] = ["KHR_materials_unlit", "ACME_warp"]
    with pytest.raises(MeshError, match=r"x\.glb: needs the glTF extension ACME_warp, which "
                       r"deftransfer does not read"):
        read_mesh(g.glb(tmp_path / "x.glb"))
    g.doc["extensionsRequired"] = ["KHR_materials_unlit", "KHR_texture_transform"]
    assert len(read_mesh(g.glb(tmp_path / "y.glb")).F) == len(SPHERE[1])


def test_an_accessor_without_data_is_never_read_as_zeros(tmp_path):
    """What Draco-compressed files look like to a reader without Draco: refused."""
    g = sphere_gltf()
    del g.doc["accessors"][0]["bufferView"]
    with pytest.raises(MeshError, match=r"accessor 0 cannot be read \(it holds no data \(no "
                       r"bufferView; compressed data that was not decoded"):
        read_mesh(g.glb(tmp_path / "empty.glb"))


def test_a_sparse_accessor_without_a_view_starts_from_zeros(tmp_path):
    V, F = SPHERE
    g = Gltf()
    every = np.arange(len(V))
    g.doc["accessors"].append({"componentType": 5126, "count": len(V), "type": "VEC3",
                               "sparse": {"count": len(V), "indices": {
                                   "bufferView": g.view(every.astype("<u2").tobytes()),
                                   "componentType": 5123},
                                   "values": {"bufferView": g.view(V.astype("<f4").tobytes())}}})
    g.mesh(V, F, position=0)
    np.testing.assert_array_equal(read_mesh(g.glb(tmp_path / "s.glb")).V, f32(V))


@pytest.mark.parametrize("dtype, normalized, top", [("<i2", True, 32767), ("<u2", True, 65535),
                                                    ("i1", True, 127), ("<u2", False, None)])
def test_quantized_positions_are_dequantized_exactly(tmp_path, dtype, normalized, top):
    """KHR_mesh_quantization as gltfpack writes it: integer positions, the node's scale
    and offset mapping them back."""
    V, F = SPHERE
    levels = top or 1000
    lo = 0 if dtype.startswith("<u") else -levels
    q = np.rint((V + 1) / 2 * (levels - lo) + lo).astype(dtype)
    g = Gltf()
    g.doc["extensionsUsed"] = g.doc["extensionsRequired"] = ["KHR_mesh_quantization"]
    position = g.accessor(q, "VEC3", dtype, **({"normalized": True} if normalized else {}))
    unit = q.astype(float) / top if normalized else q.astype(float)
    if dtype.startswith("<i") or dtype == "i1":
        unit = np.maximum(unit, -1.0)
    g.mesh(V, F, position=position, node={"scale": [2, 3, 4], "translation": [1, 0, 0]})
    mesh = read_mesh(g.glb(tmp_path / "q.glb"))
    np.testing.assert_array_equal(mesh.V, unit * [2, 3, 4] + [1, 0, 0])


def test_a_missing_decoder_names_the_extension_the_extra_and_a_converter(tmp_path, monkeypatch):
    from deftransfer.io.gltf import asset

    g = sphere_gltf()
    g.doc["extensionsUsed"] = g.doc["extensionsRequired"] = ["KHR_draco_mesh_compression"]
    monkeypatch.setitem(asset.GEOMETRY_EXTENSIONS, "KHR_draco_mesh_compression",
                        ("draco", "deftransfer_has_no_such_module", "or save it uncompressed"))
    with pytest.raises(MeshError, match=r"d\.glb: is compressed with KHR_draco_mesh_compression; "
                       r"install the decoder: pip install 'deftransfer\[draco\]', or save"):
        read_mesh(g.glb(tmp_path / "d.glb"))
    g.doc["extensionsRequired"] = []  # only used: still refused, never read as zeros
    with pytest.raises(MeshError, match=r"is compressed with KHR_draco_mesh_compression"):
        read_mesh(g.glb(tmp_path / "e.glb"))


def test_draco_compressed_positions_are_decoded(tmp_path):
    DracoPy = pytest.importorskip("DracoPy")
    V, F = SPHERE
    data = DracoPy.encode(V, F, quantization_bits=16, preserve_order=True)
    decoded = DracoPy.decode(data)
    uid = next(a["unique_id"] for a in decoded.attributes if a["attribute_type"] == 0)
    g = Gltf()
    g.doc["extensionsUsed"] = g.doc["extensionsRequired"] = ["KHR_draco_mesh_compression"]
    g.doc["accessors"] = [{"componentType": 5126, "count": len(V), "type": "VEC3"},
                          {"componentType": 5125, "count": F.size, "type": "SCALAR"}]
    draco = {"bufferView": g.view(data), "attributes": {"POSITION": uid}}
    g.doc["meshes"] = [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1,
                                        "extensions": {"KHR_draco_mesh_compression": draco}}]}]
    g.doc["nodes"], g.doc["scenes"] = [{"mesh": 0, "translation": [0, 5, 0]}], [{"nodes": [0]}]
    mesh = read_mesh(g.glb(tmp_path / "draco.glb"))
    np.testing.assert_allclose(mesh.V, V + [0, 5, 0], atol=2 / 2**16 * 2)
    np.testing.assert_array_equal(np.sort(np.sort(mesh.F, 1), 0), np.sort(np.sort(F, 1), 0))


def test_meshopt_compressed_views_are_decoded(tmp_path):
    meshopt = pytest.importorskip("meshopt")
    V, F = SPHERE
    g = Gltf()
    g.doc["extensionsUsed"] = g.doc["extensionsRequired"] = ["EXT_meshopt_compression"]
    g.doc["buffers"].append({"byteLength": 12 * len(V) + 4 * F.size,
                             "extensions": {"EXT_meshopt_compression": {"fallback": True}}})
    views = []
    for X, mode, stride in ((V.astype("<f4"), "ATTRIBUTES", 12),
                            (F.astype("<u4").ravel(), "TRIANGLES", 4)):
        packed = meshopt.encode_gltf_buffer(X.reshape(len(X), -1) if mode == "ATTRIBUTES"
                                            else X, mode)
        view = g.view(packed)
        g.doc["bufferViews"][view] = {"buffer": 1, "byteLength": X.nbytes, "byteStride": stride,
                                      "extensions": {"EXT_meshopt_compression": {
                                          "buffer": 0, "byteOffset": g.doc["bufferViews"][view][
                                              "byteOffset"], "byteLength": len(packed),
                                          "byteStride": stride, "count": len(X), "mode": mode}}}
        if mode == "TRIANGLES":
            del g.doc["bufferViews"][view]["byteStride"]
        views.append(view)
    g.doc["accessors"] = [{"bufferView": views[0], "componentType": 5126, "count": len(V),
                           "type": "VEC3"},
                          {"bufferView": views[1], "componentType": 5125, "count": F.size,
                           "type": "SCALAR"}]
    g.doc["meshes"] = [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}]
    g.doc["nodes"], g.doc["scenes"] = [{"mesh": 0}], [{"nodes": [0]}]
    mesh = read_mesh(g.glb(tmp_path / "meshopt.glb"))
    np.testing.assert_array_equal(mesh.V, f32(V))
    # The index codec may rotate a triangle's corners (the same triangle, facing the same way).
    turn = np.argmin(mesh.F, axis=1)[:, None]
    rotated = np.take_along_axis(mesh.F, (turn + np.arange(3)) % 3, axis=1)
    turn = np.argmin(F, axis=1)[:, None]
    np.testing.assert_array_equal(rotated, np.take_along_axis(F, (turn + np.arange(3)) % 3, 1))


# --------------------------------------------------------------------------------------
# Scenes of several meshes


def helmet(tmp_path) -> Path:
    """Three meshes under a parent node: named nodes, a material each, one unnamed."""
    V, F = SPHERE
    g = Gltf()
    g.doc["materials"] = [{"name": "metal"}, {"name": "glass"}]
    g.doc["nodes"].append({"name": "root", "translation": [0, 10, 0], "children": []})
    g.doc["scenes"][0]["nodes"].append(0)
    for k, (name, at) in enumerate((("shell", 0), ("visor", 3), (None, 6))):
        node = g.mesh(V, F, name=f"mesh-{k}", material=k % 2,
                      node={"translation": [at, 0, 0], **({"name": name} if name else {})})
        g.doc["scenes"][0]["nodes"].remove(node)
        g.doc["nodes"][0]["children"].append(node)
    return g.glb(tmp_path / "helmet.glb")


def test_a_scene_of_several_meshes_is_one_mesh_of_named_parts(tmp_path):
    mesh = read_mesh(helmet(tmp_path))
    V, F = SPHERE
    assert mesh.parts.names == ("shell", "visor", "mesh-2") and mesh.parts.kind == "mesh"
    assert mesh.materials.names == ("metal", "glass")
    m = len(F)
    np.testing.assert_array_equal(mesh.parts.of_triangle, np.repeat([0, 1, 2], m))
    np.testing.assert_array_equal(mesh.materials.of_triangle, np.repeat([0, 1, 0], m))
    for k, at in enumerate((0, 3, 6)):  # node transforms composed, parts never welded
        np.testing.assert_array_equal(mesh.V[k * len(V) : (k + 1) * len(V)],
                                      f32(V) + [at, 10, 0])
    np.testing.assert_array_equal(mesh.F[m : 2 * m], F + len(V))


def test_a_scene_read_again_keeps_its_parts_and_materials(tmp_path):
    """As the transfer reads its target again: the results get a primitive per material."""
    from deftransfer.io import reread_mesh

    mesh = read_mesh(helmet(tmp_path))
    again = reread_mesh(mesh.path, V=mesh.V, F=mesh.F, sha256=mesh.sha256, layout={})
    assert again.parts.names == mesh.parts.names and again.materials.names == ("metal", "glass")
    visor = read_mesh(mesh.path, "visor")
    picked = reread_mesh(mesh.path, V=visor.V, F=visor.F, sha256=visor.sha256, layout={})
    assert picked.parts is None and np.array_equal(picked.V, visor.V)


def test_object_picks_one_mesh_by_node_or_mesh_name(tmp_path):
    from deftransfer.io import read_gltf

    path = helmet(tmp_path)
    visor = read_gltf(path, object="visor")
    np.testing.assert_array_equal(visor.V, f32(SPHERE[0]) + [3, 10, 0])
    assert visor.parts is None
    np.testing.assert_array_equal(read_gltf(path, object="mesh-2").V, visor.V + [3, 0, 0])
    with pytest.raises(MeshError, match=r"helmet\.glb: its scene has no mesh or node named "
                       r"'chin'; its meshes are 'shell', 'visor', 'mesh-2'"):
        read_gltf(path, object="chin")


# --------------------------------------------------------------------------------------
# Skins


def skinned(tmp_path, *, joints=True, weights=None, ibm=None, nodes=None) -> Path:
    """The sphere skinned to two joints: a parent at (1, 2, 3), a child scaled by 2."""
    V, F = SPHERE
    g = Gltf()
    extra = {}
    if joints:
        J = np.zeros((len(V), 4), "u1")
        J[:, 1] = 1
        W = np.zeros((len(V), 4))
        W[:, :2] = 0.5 if weights is None else weights
        extra = {"JOINTS_0": g.accessor(J, "VEC4", "u1"), "WEIGHTS_0": g.accessor(W, "VEC4")}
    node = g.mesh(V, F, node={"skin": 0, "translation": [9, 9, 9]})
    g.doc["meshes"][0]["primitives"][0]["attributes"].update(extra)
    g.doc["nodes"] += nodes or [{"translation": [1, 2, 3], "children": [2]}, {"scale": [2, 2, 2]}]
    g.doc["scenes"][0]["nodes"] = [node, 1]
    skin = {"name": "rig", "joints": [1, 2]}
    if ibm is not None:
        skin["inverseBindMatrices"] = g.accessor(np.asarray(ibm).reshape(2, 16), "MAT4")
    g.doc["skins"] = [skin]
    return g.glb(tmp_path / "skinned.glb")


def test_a_skin_places_its_mesh_as_viewers_show_it(tmp_path):
    """Every vertex by its joints' world transforms times their inverse bind matrices,
    blended by its weights; glTF ignores the skinned mesh node's own transform."""
    V = f32(SPHERE[0])
    ibm = np.stack([np.eye(4), np.eye(4)])
    ibm[1][:3, :3] /= 2  # the child's bind matrix undoes its scale: both joints agree
    ibm[1][3, :3] = 0  # (column-major storage: translation in the last row)
    mesh = read_mesh(skinned(tmp_path, ibm=ibm.transpose(0, 2, 1)))
    np.testing.assert_allclose(mesh.V, V + [1, 2, 3], rtol=0, atol=1e-12)
    blended = read_mesh(skinned(tmp_path))  # no bind matrices: half plain, half scaled
    np.testing.assert_allclose(blended.V, 1.5 * V + [1, 2, 3], rtol=0, atol=1e-12)


@pytest.mark.parametrize("case, why", [
    ({"joints": False}, r"its vertices are not assigned to joints"),
    ({"weights": 0.0}, r"42 vertices have no joint weight \(unassigned\)"),
    ({"nodes": [{"translation": [1, 2, 3]}]}, r"its joint node 2 is not in the scene"),
    ({"ibm": np.zeros((2, 4, 4))}, r"an inverse bind matrix cannot be inverted"),
])
def test_a_bad_skin_falls_back_to_the_mesh_with_a_warning(tmp_path, case, why):
    with pytest.warns(DeftransferWarning, match=rf"skinned\.glb: 'rig' cannot place its mesh "
                      rf"\({why}.*\); the mesh is read at its own positions"):
        mesh = read_mesh(skinned(tmp_path, **case))
    np.testing.assert_array_equal(mesh.V, f32(SPHERE[0]) + [9, 9, 9])


def test_poses_of_a_skinned_mesh_follow_its_skin(tmp_path):
    V, F = SPHERE
    path = skinned(tmp_path)
    doc_path = tmp_path / "morph.glb"
    g = Gltf()
    g.doc = json.loads(json.dumps(_json(path)))
    g.bin = bytearray(_binary(path))
    g.doc["meshes"][0]["primitives"][0]["targets"] = [
        {"POSITION": g.accessor(np.tile([0.0, 1.0, 0.0], (len(V), 1)), "VEC3")}]
    reference = read_mesh(g.glb(doc_path))
    _, poses = glb_poses(doc_path, reference)
    np.testing.assert_allclose(poses[0], reference.V + [0, 1.5, 0], atol=1e-12)


def _json(path: Path) -> dict:
    data = path.read_bytes()
    return json.loads(data[20 : 20 + struct.unpack_from("<I", data, 12)[0]])


def _binary(path: Path) -> bytes:
    data = path.read_bytes()
    return data[28 + struct.unpack_from("<I", data, 12)[0] :]


def test_pose_errors_are_pose_errors(tmp_path):
    g = sphere_gltf()
    with pytest.raises(PoseError, match=r"has no mesh with morph targets"):
        glb_poses(g.gltf(tmp_path / "m.gltf"), read_mesh(tmp_path / "m.gltf"))


# --------------------------------------------------------------------------------------
# The commands: --object, object:


def test_object_in_the_cli_and_the_config(tmp_path, capsys):
    from helpers import run_cli, write_obj_text

    path = helmet(tmp_path)
    src = write_obj_text(tmp_path / "src.obj", *SPHERE)
    (tmp_path / "m.yml").write_text("markers: [[0, 0], [5, 5], [9, 9], [20, 20]]\n")
    code, out, err = run_cli(["correspond", str(src), str(path), str(tmp_path / "m.yml"),
                              "--out", str(tmp_path / "out"), "--no-html", "-q"], capsys)
    assert code == 0
    assert "target helmet.glb: 3 parts by mesh: 'shell', 'visor', 'mesh-2'" in err
    code, out, err = run_cli(["correspond", str(src), str(path), str(tmp_path / "m.yml"),
                              "--out", str(tmp_path / "one"), "--no-html", "-q",
                              "--object", "visor"], capsys)
    assert code == 0 and "3 parts" not in err
    code, _, err = run_cli(["correspond", str(src), str(path), str(tmp_path / "m.yml"),
                            "--out", str(tmp_path / "x"), "--object", "chin"], capsys)
    assert code != 0
    assert "--object 'chin': neither" in err and "has a mesh or node of that name" in err
    from deftransfer.io import read_config

    (tmp_path / "job.yml").write_text(f"source: {{reference: {src.name}}}\n"
                                      f"target: {{reference: {path.name}, object: visor}}\n"
                                      "markers: [[0, 0], [5, 5]]\n")
    assert read_config(tmp_path / "job.yml").target_object == "visor"

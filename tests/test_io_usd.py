"""USD out and in (deftransfer.io.usd), checked by usd-core's own validators and read back
by deftransfer and by Blender's own USD importer (the bpy wheel, one run for the module)."""

from __future__ import annotations

import os
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, bend, run_cli, usd_validation_errors

from deftransfer.errors import MeshError, PoseError
from deftransfer.geometry import bbox_diagonal
from deftransfer.io import read_obj, read_usd, usd_poses

pxr = pytest.importorskip("pxr", reason="usd-core is not installed: pip install "
                          "'deftransfer[usd]'")
from pxr import Gf, Usd, UsdGeom, UsdSkel  # noqa: E402

KINDS = ("usd", "usda", "usdz")
FPS = 24


def tube(rings: int, segments: int, *, radius: float, height: float) -> np.ndarray:
    """Vertices of a tube along y: ``rings`` rings of ``segments`` (ring-major)."""
    a = 2 * np.pi * np.arange(segments) / segments
    y = np.linspace(0, height, rings)
    return np.stack([np.tile(radius * np.cos(a), rings), np.repeat(y, segments),
                     np.tile(radius * np.sin(a), rings)], axis=1)


def tube_obj(path: Path, V: np.ndarray, rings: int, segments: int, *,
             materials: bool = True) -> Path:
    """An OBJ of quads with UVs (a seam where the tube closes), smooth ``vn`` records and,
    with ``materials``, two materials from a ``.mtl`` beside it (the lower and upper half)."""
    lines = []
    if materials:
        (path.parent / "tube.mtl").write_text("newmtl skin\nKd 0.8 0.5 0.4\n"
                                              "newmtl cloth\nKd 0.1 0.2 0.9\nd 0.5\n")
        lines.append("mtllib tube.mtl")
    lines += [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in V]
    lines += [f"vt {u / segments:.6g} {r / (rings - 1):.6g}"
              for r in range(rings) for u in range(segments + 1)]
    lines += [f"vn {x:.6g} 0 {z:.6g}" for x, _, z in V / np.linalg.norm(V * [1, 0, 1], axis=1,
                                                                        keepdims=True)]
    for r in range(rings - 1):
        if materials and r in (0, (rings - 1) // 2):
            lines.append(f"usemtl {'skin' if r == 0 else 'cloth'}")
        for s in range(segments):
            v = [r * segments + s, r * segments + (s + 1) % segments,
                 (r + 1) * segments + (s + 1) % segments, (r + 1) * segments + s]
            t = [r * (segments + 1) + s, r * (segments + 1) + s + 1,
                 (r + 1) * (segments + 1) + s + 1, (r + 1) * (segments + 1) + s]
            corners = zip(v, t, strict=True)
            lines.append("f " + " ".join(f"{a + 1}/{b + 1}/{a + 1}" for a, b in corners))
    path.write_text("\n".join(lines) + "\n")
    return path


def cli(args: list) -> None:
    """``deftransfer ARGS --quiet`` in this process (module fixtures have no capsys)."""
    from deftransfer.cli import main

    assert main([*map(str, args), "--quiet"]) == 0


@pytest.fixture(scope="module")
def case(tmp_path_factory) -> dict:
    """A tube source with 3 shapes (one moving only its top) and a 6-frame clip, a wider,
    shorter quad tube target with UVs, normals and 2 materials; results as OBJ and USD."""
    d = tmp_path_factory.mktemp("usd")
    rings, segments = 9, 12
    Vs, Vt = tube(rings, segments, radius=0.5, height=3.0), tube(rings, segments, radius=0.8,
                                                               height=2.0)
    source = tube_obj(d / "source.obj", Vs, rings, segments, materials=False)
    target = tube_obj(d / "target.obj", Vt, rings, segments)
    top = Vs.copy()
    top[Vs[:, 1] > 2.5] *= [1.3, 1.0, 1.3]
    shapes = {"bend": bend(Vs, 0.4), "bendBack": bend(Vs, -0.3), "top wide": top}
    clip = [bend(Vs, a) for a in np.linspace(0.1, 0.6, 6)]
    for name, V in [*shapes.items(), *((f"c{k}", V) for k, V in enumerate(clip))]:
        tube_obj(d / f"{name}.obj", V, rings, segments, materials=False)
    (d / "markers.yml").write_text("markers:\n" + "".join(
        f"  - [{i}, {i}]\n" for i in (0, 3, 6, 9, 50, 56, 100, 104)))
    cli(["correspond", source, target, d / "markers.yml", "--out", d / "shapes",
                    "--no-html"])
    formats = ",".join(("obj", *KINDS))
    cli(["transfer", "--poses", *(d / f"{n}.obj" for n in shapes), "--shapes",
                    "--format", formats, "--out", d / "shapes", "--no-html"])
    (d / "clip").mkdir()
    os.link(d / "shapes" / "correspondence.npz", d / "clip" / "correspondence.npz")
    cli(["transfer", "--poses", *(d / f"c{k}.obj" for k in range(6)), "--fps",
                    str(FPS), "--format", formats, "--out", d / "clip", "--no-html",
                    ])
    want = {"shapes": np.stack([read_obj(d / "shapes" / f"{n}.obj").V for n in shapes]),
            "clip": np.stack([read_obj(d / "clip" / f"c{k}.obj").V for k in range(6)])}
    return {"dir": d, "target": read_obj(target), "names": list(shapes), "want": want,
            "rings": rings, "segments": segments}


def results(case) -> list[tuple[str, Path]]:
    return [(what, case["dir"] / what / f"target.{kind}")
            for what in ("shapes", "clip") for kind in KINDS]


def close(got, want, V) -> float:
    return float(np.abs(np.asarray(got, np.float64) - want).max() / bbox_diagonal(V))


def test_every_result_passes_all_of_usd_cores_validators(case):
    for _, path in results(case):
        assert usd_validation_errors(path) == [], path


def test_the_usdz_is_one_stored_crate_file_aligned_to_64_bytes(case):
    for what in ("shapes", "clip"):
        path = case["dir"] / what / "target.usdz"
        with zipfile.ZipFile(path) as z:
            (info,) = z.infolist()
        assert info.filename == "target.usdc" and info.compress_type == zipfile.ZIP_STORED
        start = info.header_offset + 30 + len(info.filename) + len(info.extra)
        assert start % 64 == 0
        assert path.read_bytes()[start : start + 8] == b"PXR-USDC"


def test_deftransfer_reads_back_the_target_and_the_poses(case):
    V = case["target"].V
    for what, path in results(case):
        mesh = read_usd(path)
        assert close(mesh.V, V, V) < 1e-7 and np.array_equal(mesh.F, case["target"].F)
        names, poses = usd_poses(path, mesh)
        assert close(poses, case["want"][what], V) < 1e-6, path
        assert names == (case["names"] if what == "shapes"
                         else [f"target-{k:04d}" for k in range(1, 7)])


def test_shapes_are_named_sparse_blend_shapes_bound_in_a_skel_root(case):
    stage = Usd.Stage.Open(str(case["dir"] / "shapes" / "target.usda"))
    root = stage.GetDefaultPrim()
    assert root.IsA(UsdSkel.Root) and root.GetName() == "target"
    (mesh,) = [p for p in Usd.PrimRange(root) if p.IsA(UsdGeom.Mesh)]
    binding = UsdSkel.BindingAPI(mesh)
    assert list(binding.GetBlendShapesAttr().Get()) == case["names"]
    targets = binding.GetBlendShapeTargetsRel().GetTargets()
    assert [t.name for t in targets] == ["bend", "bendBack", "top_wide"]
    assert binding.GetSkeletonRel().GetTargets()[0].HasPrefix(root.GetPath())
    n = len(case["target"].V)
    counts = [len(UsdSkel.BlendShape(stage.GetPrimAtPath(t)).GetPointIndicesAttr().Get()
                  or range(n)) for t in targets]
    # "top wide" moves only the target's top (still vertices stay at rest): sparse.
    assert counts[:2] == [n, n] and 0 < counts[2] < n // 2
    assert UsdSkel.BlendShape(stage.GetPrimAtPath(targets[0])).GetNormalOffsetsAttr().Get()


def test_a_clip_is_the_points_time_samples_at_the_frame_rate(case):
    stage = Usd.Stage.Open(str(case["dir"] / "clip" / "target.usd"))
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1, 6)
    assert stage.GetTimeCodesPerSecond() == FPS == stage.GetFramesPerSecond()
    (mesh,) = [UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    assert mesh.GetPointsAttr().GetTimeSamples() == [1, 2, 3, 4, 5, 6]
    assert mesh.GetNormalsAttr().GetTimeSamples() == [1, 2, 3, 4, 5, 6]
    np.testing.assert_allclose(np.array(mesh.GetPointsAttr().Get(4)), case["want"]["clip"][3],
                               atol=1e-6)


def test_the_targets_quads_uvs_normals_and_materials_are_carried(case):
    rings, segments = case["rings"], case["segments"]
    for what in ("shapes", "clip"):
        stage = Usd.Stage.Open(str(case["dir"] / what / "target.usd"))
        assert UsdGeom.GetStageUpAxis(stage) == "Y"
        assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
        (mesh,) = [UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
        assert list(mesh.GetFaceVertexCountsAttr().Get()) == [4] * ((rings - 1) * segments)
        st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
        assert st.GetInterpolation() == "faceVarying"
        uv = np.array(st.ComputeFlattened())
        assert uv.shape == ((rings - 1) * segments * 4, 2)
        np.testing.assert_allclose(uv[:4], [[0, 0], [1 / 12, 0], [1 / 12, 1 / 8], [0, 1 / 8]],
                                   atol=1e-6)
        # One vn record per vertex: vertex normals (blend shapes' normal offsets are per
        # point in any case).
        assert mesh.GetNormalsInterpolation() == "vertex"
        subsets = UsdGeom.Subset.GetGeomSubsets(mesh, "face", "materialBind")
        assert [s.GetPrim().GetName() for s in subsets] == ["skin", "cloth"]
        half = (rings - 1) // 2 * segments
        assert list(subsets[1].GetIndicesAttr().Get()) == list(range(half, 2 * half))
        material, _ = UsdShadeBound(subsets[1].GetPrim())
        shader = material.ComputeSurfaceSource()[0]
        assert shader.GetInput("diffuseColor").Get() == Gf.Vec3f(0.1, 0.2, 0.9)
        assert shader.GetInput("opacity").Get() == 0.5


def test_a_clip_of_a_flat_shaded_target_keeps_its_hard_edges(tmp_path):
    """The OBJ's own normal layout (a vn per face of the cube), face-varying, recomputed
    for every frame as the OBJ results' normals are."""
    from helpers import QUAD_OBJ

    from deftransfer.io import recomputed_normals
    from deftransfer.io.usd import usd_files
    from deftransfer.mesh import PoseSet

    (tmp_path / "cube.obj").write_text(QUAD_OBJ)
    (tmp_path / "cube.mtl").write_text("newmtl skin\nKd 0.8 0.6 0.5\n")
    cube = read_obj(tmp_path / "cube.obj")
    frames = np.stack([cube.V, cube.V * [1, 2, 1]])
    (name, data), = usd_files("usda")(PoseSet(mesh=cube, V_poses=frames, names=("a", "b"),
                                              name="cube"))
    (tmp_path / name).write_bytes(data)
    stage = Usd.Stage.Open(str(tmp_path / name))
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/cube/cube_mesh"))
    assert mesh.GetNormalsInterpolation() == "faceVarying"
    want = recomputed_normals(cube, frames[1])[cube.corner_vn]
    want /= np.linalg.norm(want, axis=1, keepdims=True)
    np.testing.assert_allclose(np.array(mesh.GetNormalsAttr().Get(2)), want, atol=1e-6)
    assert usd_validation_errors(tmp_path / name) == []


def UsdShadeBound(prim):
    from pxr import UsdShade

    return UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()


def stage_file(path: Path, meshes: dict, *, up: str = "Y", meters: float = 1.0,
               shapes: dict | None = None) -> Path:
    """A USD stage of ``meshes`` {name: (V, faces, translate)} under a default prim, with
    ``shapes`` {name: (mesh name, offsets, indices or None)} as bound blend shapes."""
    stage = Usd.Stage.CreateNew(str(path))
    root = UsdSkel.Root.Define(stage, "/scene")
    stage.SetDefaultPrim(root.GetPrim())
    UsdGeom.SetStageUpAxis(stage, up)
    UsdGeom.SetStageMetersPerUnit(stage, meters)
    for name, (V, faces, move) in meshes.items():
        xf = UsdGeom.Xform.Define(stage, f"/scene/{name}_xf")
        xf.AddTranslateOp().Set(Gf.Vec3d(*move))
        mesh = UsdGeom.Mesh.Define(stage, f"/scene/{name}_xf/{name}")
        mesh.CreatePointsAttr([Gf.Vec3f(*map(float, v)) for v in V])
        mesh.CreateFaceVertexCountsAttr([len(f) for f in faces])
        mesh.CreateFaceVertexIndicesAttr([int(i) for f in faces for i in f])
    for shape_name, (mesh_name, offsets, indices) in (shapes or {}).items():
        mesh = stage.GetPrimAtPath(f"/scene/{mesh_name}_xf/{mesh_name}")
        shape = UsdSkel.BlendShape.Define(stage, mesh.GetPath().AppendChild(shape_name))
        shape.CreateOffsetsAttr([Gf.Vec3f(*map(float, o)) for o in offsets])
        if indices is not None:
            shape.CreatePointIndicesAttr([int(i) for i in indices])
        binding = UsdSkel.BindingAPI.Apply(mesh)
        names = list(binding.GetBlendShapesAttr().Get() or []) + [shape_name]
        binding.CreateBlendShapesAttr(names)
        binding.CreateBlendShapeTargetsRel().AddTarget(shape.GetPath())
    stage.Save()
    return path


QUAD = (np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]]), [[0, 1, 2, 3]])
TRI = (np.array([[0, 0, 0], [1, 0, 0], [0, 0, 1.0]]), [[0, 2, 1]])


def test_a_stage_of_several_meshes_is_one_mesh_of_parts_in_the_stage_frame(tmp_path):
    path = stage_file(tmp_path / "head.usda", {"skin": (*QUAD, (0, 0, 0)),
                                               "teeth": (*TRI, (5, 0, 0))})
    mesh = read_usd(path)
    assert mesh.parts.names == ("skin", "teeth") and mesh.parts.kind == "mesh"
    assert mesh.parts.of_triangle.tolist() == [0, 0, 1]
    assert mesh.F.tolist() == [[0, 1, 2], [0, 2, 3], [4, 6, 5]]
    np.testing.assert_array_equal(mesh.V[4:], TRI[0] + [5, 0, 0])


def test_a_usd_source_gives_its_blend_shapes_as_poses_in_the_stage_frame(tmp_path):
    path = stage_file(tmp_path / "face.usdc", {"skin": (*QUAD, (0, 0, 1)),
                                               "teeth": (*TRI, (5, 0, 0))},
                      shapes={"smile": ("skin", [[0, 0, 0.5]], [2]),
                              "bite": ("teeth", [[0, 1, 0]] * 3, None)})
    mesh = read_usd(path)
    names, V = usd_poses(path, mesh)
    assert names == ["smile", "bite"]
    want = np.stack([mesh.V, mesh.V])
    want[0, 2, 2] += 0.5
    want[1, 4:, 1] += 1
    np.testing.assert_allclose(np.asarray(V), want)


def test_a_z_up_usd_target_gets_z_up_results_in_its_units(case, tmp_path):
    """A USD target (read as one: USD in), its results in its frame and units."""
    V = case["target"].V
    zup = tmp_path / "zup.usda"
    faces = case["target"].F.tolist()
    stage_file(zup, {"body": (V @ [[1, 0, 0], [0, 0, 1], [0, -1, 0]], faces, (0, 0, 0))},
               up="Z", meters=0.01)
    d = case["dir"]
    out = tmp_path / "out"
    cli(["correspond", d / "source.obj", zup, d / "markers.yml", "--out", out,
                    "--no-html"])
    cli(["transfer", "--poses", d / "bend.obj", "--format", "usda,obj", "--out",
                    out, "--no-html"])
    stage = Usd.Stage.Open(str(out / "zup.usda"))
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    assert usd_validation_errors(out / "zup.usda") == []
    names, poses = usd_poses(out / "zup.usda", read_usd(out / "zup.usda"))
    assert close(poses[0], read_obj(out / "bend.obj").V, V) < 1e-6


@pytest.mark.parametrize("content, why", [
    (b"", "the file is empty"),
    (b"\x00garbage\xff" * 50, "not a readable USD file"),
    ("truncated", "not a readable USD file"),
    ("no mesh", "the stage has no mesh"),
])
def test_bad_usd_files_get_one_line(case, tmp_path, capsys, content, why):
    path = tmp_path / "bad.usd"
    if content == "truncated":
        data = (case["dir"] / "clip" / "target.usd").read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif content == "no mesh":
        stage = Usd.Stage.CreateNew(str(path))
        stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/empty").GetPrim())
        stage.Save()
    else:
        path.write_bytes(content)
    with pytest.raises(MeshError, match=f"^{path}: {why}"):
        read_usd(path)
    d = case["dir"]
    code, out, err = run_cli(["correspond", d / "source.obj", path, d / "markers.yml",
                              "--out", tmp_path / "out", "--no-html"], capsys)
    assert code != 0 and err.count("\n") == 1 and why in err
    assert not (tmp_path / "out").exists()


def test_a_blend_shape_of_another_topology_is_refused(tmp_path):
    path = stage_file(tmp_path / "face.usda", {"skin": (*QUAD, (0, 0, 0))},
                      shapes={"smile": ("skin", [[0, 0, 1]] * 3, None)})
    with pytest.raises(PoseError, match=r"blend shape /scene/skin_xf/skin/smile: has 3 "
                       r"offsets for a mesh of 4 points \(a blend shape of another topology\)"):
        usd_poses(path, read_usd(path))
    path = stage_file(tmp_path / "face2.usda", {"skin": (*QUAD, (0, 0, 0))},
                      shapes={"smile": ("skin", [[0, 0, 1]], [7])})
    with pytest.raises(PoseError, match=r"its pointIndices do not fit the mesh's 4 points"):
        usd_poses(path, read_usd(path))


# --------------------------------------------------------------------------------------
# Blender's own USD importer


def bpy_python() -> str | None:
    from test_blender_addon import bpy_python as found

    return found()


@pytest.fixture(scope="module")
def in_blender(case, tmp_path_factory) -> dict:
    python = bpy_python()
    if python is None:
        pytest.skip("no Python with the bpy module: set DEFTRANSFER_BPY_PYTHON")
    out = tmp_path_factory.mktemp("blender") / "out.npz"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    done = subprocess.run([python, str(ROOT / "tests" / "blender" / "usd_import.py"), str(out),
                           *(str(p) for _, p in results(case))], capture_output=True,
                          text=True, env=env, check=False, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return dict(np.load(out))


def test_blender_reads_the_shape_keys_and_frames_equal_to_the_obj_results(case, in_blender):
    V = case["target"].V
    for k, (what, path) in enumerate(results(case)):
        got = {name[len(f"{k}_"):]: value for name, value in in_blender.items()
               if name.startswith(f"{k}_")}
        assert got["materials"] == 2 and got["uv_layers"] == 1, path
        if what == "shapes":
            assert got["keys"].tolist() == ["Basis", *case["names"]]
            assert close(got["key_co"][0], V, V) < 1e-6
            assert close(got["key_co"][1:], case["want"]["shapes"], V) < 1e-6, path
        else:
            assert got["range"].tolist() == [1, 6]
            assert close(got["frames"], case["want"]["clip"], V) < 1e-6, path


def test_an_aborted_result_leaves_no_scratch_file(case, tmp_path):
    """A failed run aborts its sinks: the scratch crate beside the staged file goes, and
    the staged file is closed (the staging removes it)."""
    from deftransfer.io.usd import usd_opener
    from deftransfer.mesh import PoseHeader

    target = case["target"]
    for kind in KINDS:
        staged = open(tmp_path / f"target.{kind}", "wb")
        sink = usd_opener(kind)(lambda name, fh=staged: fh,
                                PoseHeader(mesh=target, names=("a", "b"), fps=24))
        sink.write(target.V[None], ("a",), ("",))
        assert list(tmp_path.glob(".usd-part-*"))
        sink.abort()
        assert staged.closed and not list(tmp_path.glob(".usd-part-*"))

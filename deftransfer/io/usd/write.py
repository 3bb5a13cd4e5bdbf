"""USD out: one stage per result, its poses as blend shapes or time samples (see
:mod:`deftransfer.io.usd`)."""

from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from ... import __version__
from ...errors import ConfigError, MeshError
from ...geometry import fan_corners, recomputed_normals, vertex_normals
from ...mesh import Mesh, PoseHeader, PoseSet
from ..sinks import Counter, NewFile, Sink, aborted, written_files
from .library import SUFFIXES, pxr_modules, usd_errors

#: Bytes copied at a time from the scratch file into the result.
_COPY_BYTES = 1 << 22

#: Bytes of samples held before the scratch crate file is saved again (each save appends
#: them and rewrites the file's table of contents): a few batches of poses, so that saves
#: are not made for every small batch (2000 frames of 22k points: 16.2 s saved every 16
#: frames, 14.2 s every 48) and memory stays low (the samples held, and the copy a save
#: packs, are the clip's only memory that grows between saves).
SAVE_BYTES = 1 << 24

#: usdz packages align every file's data to this many bytes (the usdz rules).
_USDZ_ALIGN = 64


@dataclasses.dataclass(frozen=True)
class StageUnits:
    """What a stage says of its frame: its up axis ("Y" or "Z") and metres per unit."""

    up_axis: str = "Y"
    meters_per_unit: float = 1.0


def stage_units(mesh: Mesh) -> StageUnits:
    """The up axis and units of the file ``mesh`` was read from: a USD file's own, Y-up
    metres for others (the conventions of OBJ as Blender writes it, and of glTF)."""
    if mesh.path is None or mesh.path.suffix.lower() not in SUFFIXES.values():
        return StageUnits()
    pxr = pxr_modules("reading USD", MeshError)
    with usd_errors(mesh.path, MeshError):
        stage = pxr.Usd.Stage.Open(str(mesh.path), pxr.Usd.Stage.LoadNone)
    return StageUnits(str(pxr.UsdGeom.GetStageUpAxis(stage)),
                      float(pxr.UsdGeom.GetStageMetersPerUnit(stage)))


def identifier(name: str, taken: set[str]) -> str:
    """``name`` made a valid, unused USD prim name (added to ``taken``).

    >>> identifier("mouth smile", set()), identifier("1st", {"_1st"})
    ('mouth_smile', '_1st_1')
    """
    base = "".join(c if (c.isascii() and c.isalnum()) or c == "_" else "_" for c in name) or "_"
    if base[0].isdigit():
        base = "_" + base
    out, k = base, 0
    while out in taken:
        k += 1
        out = f"{base}_{k}"
    taken.add(out)
    return out


class _Surface:
    """The target's polygons, UVs, normals' layout and materials, as USD wants them."""

    def __init__(self, mesh: Mesh, *, face_varying_normals: bool) -> None:
        self.mesh = mesh
        surface = mesh.surface
        self.sizes = np.asarray(mesh.polygon_sizes, np.int32)
        _, tri_corners = fan_corners(mesh.polygon_sizes)
        corners = np.empty(int(self.sizes.sum()), np.int64)
        corners[tri_corners] = mesh.F
        self.corner_v = corners.astype(np.int32)
        self.uv, self.corner_vt = surface.uv, surface.corner_uv
        # The OBJ's normal layout for a clip, face-varying, unless it is one record per
        # vertex (``vn`` k at vertex k: the camel), which is vertex normals, six times smaller.
        self.face_varying = bool(face_varying_normals and mesh.n_normals
                                 and (mesh.corner_vn >= 0).all()
                                 and not (mesh.n_normals == len(mesh.V)
                                          and np.array_equal(mesh.corner_vn, corners)))
        self.polygon_material = surface.polygon_material
        self.material_names = surface.material_names
        self.material_colors = surface.material_colors

    def normals(self, V: np.ndarray) -> np.ndarray:
        """Unit normals for positions V: one per corner (the file's layout), else per vertex."""
        if self.face_varying:
            N = recomputed_normals(self.mesh, V)[self.mesh.corner_vn]
        else:
            N = vertex_normals(V, self.mesh.F, unit=False)
        length = np.linalg.norm(N, axis=1, keepdims=True)
        N = np.divide(N, length, out=np.zeros_like(N), where=length > 0)
        N[length[:, 0] == 0] = (0.0, 0.0, 1.0)
        return N.astype(np.float32)


def _vec3f(pxr: Any, X: np.ndarray) -> Any:
    return pxr.Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(X, np.float32))


def _extent(pxr: Any, V: np.ndarray) -> Any:
    return _vec3f(pxr, np.stack([V.min(0), V.max(0)]) if len(V) else np.zeros((2, 3)))


class _UsdSink:
    """A USD result written as the poses come (:mod:`deftransfer.io.sinks`): the stage is
    built in a scratch folder beside the result, a crate layer saved every chunk (so its
    samples leave memory), then copied (or packed, for usdz) into the result."""

    def __init__(self, fh: BinaryIO, name: str, header: PoseHeader, kind: str) -> None:
        self.pxr = pxr = pxr_modules(f"--format {kind}", ConfigError)
        self.fh, self.name, self.header, self.kind = fh, name, header, kind
        self.count = Counter(header)
        self.unsaved = 0
        self.shapes = header.fps is None
        self.scratch = _scratch_dir(fh)
        layer_suffix = ".usda" if kind == "usda" else ".usdc"
        self.layer_path = os.path.join(self.scratch, Path(name).stem + layer_suffix)
        mesh = header.mesh
        self.surface = _Surface(mesh, face_varying_normals=not self.shapes)
        self.V0 = np.asarray(mesh.V, np.float64)
        self.N0 = self.surface.normals(self.V0)
        self.layer = pxr.Sdf.Layer.CreateNew(self.layer_path)
        self.stage = pxr.Usd.Stage.Open(self.layer)
        self.mesh_prim, self.blend_shapes = self._build(StageUnits() if mesh.path is None
                                                        else stage_units(mesh))

    def _build(self, units: StageUnits) -> tuple[Any, list[Any]]:
        pxr, stage, header, surface = self.pxr, self.stage, self.header, self.surface
        Sdf, UsdGeom, UsdSkel = pxr.Sdf, pxr.UsdGeom, pxr.UsdSkel
        taken: set[str] = set()
        stem = header.mesh.path.stem if header.mesh.path else "mesh"
        mesh_name = identifier(stem if stem != Path(self.name).stem else stem + "_mesh", taken)
        root_name = identifier(Path(self.name).stem, taken)
        root_path = Sdf.Path("/" + root_name)
        root = (UsdSkel.Root.Define(stage, root_path) if self.shapes
                else UsdGeom.Xform.Define(stage, root_path))
        stage.SetDefaultPrim(root.GetPrim())
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if units.up_axis.upper() == "Z"
                               else UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, units.meters_per_unit)
        self.layer.documentation = f"deftransfer {__version__}"
        P = len(header.names)
        if not self.shapes and P:
            stage.SetStartTimeCode(1)
            stage.SetEndTimeCode(P)
            stage.SetTimeCodesPerSecond(header.fps)
            stage.SetFramesPerSecond(header.fps)
        mesh = UsdGeom.Mesh.Define(stage, root_path.AppendChild(mesh_name))
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        mesh.CreateFaceVertexCountsAttr(pxr.Vt.IntArray.FromNumpy(surface.sizes))
        mesh.CreateFaceVertexIndicesAttr(pxr.Vt.IntArray.FromNumpy(surface.corner_v))
        mesh.CreatePointsAttr(_vec3f(pxr, self.V0))
        mesh.CreateExtentAttr(_extent(pxr, self.V0))
        mesh.CreateNormalsAttr(_vec3f(pxr, self.N0))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying if surface.face_varying
                                     else UsdGeom.Tokens.vertex)
        self._uvs(mesh)
        self._materials(mesh, root_path, taken)
        if not self.shapes:
            return mesh, []
        return mesh, self._skeleton(mesh, root_path, taken)

    def _uvs(self, mesh: Any) -> None:
        s = self.surface
        if not len(s.uv):
            return
        pxr = self.pxr
        uv, idx = s.uv, s.corner_vt
        if (idx < 0).any():  # corners without a vt record get (0, 0)
            uv, idx = np.vstack([uv, [0.0, 0.0]]), np.where(idx < 0, len(uv), idx)
        st = pxr.UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
            "st", pxr.Sdf.ValueTypeNames.TexCoord2fArray, pxr.UsdGeom.Tokens.faceVarying)
        st.Set(pxr.Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(uv, np.float32)))
        st.SetIndices(pxr.Vt.IntArray.FromNumpy(idx.astype(np.int32)))

    def _materials(self, mesh: Any, root_path: Any, taken: set[str]) -> None:
        s = self.surface
        if not s.material_names:
            return
        pxr = self.pxr
        UsdGeom, UsdShade, Sdf = pxr.UsdGeom, pxr.UsdShade, pxr.Sdf
        scope = UsdGeom.Scope.Define(self.stage, root_path.AppendChild(
            identifier("materials", taken)))
        names: set[str] = set()
        subsets: set[str] = set()
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim())
        for m, (material_name, rgba) in enumerate(zip(s.material_names, s.material_colors,
                                                      strict=True)):
            faces = np.flatnonzero(s.polygon_material == m).astype(np.int32)
            if not len(faces):
                continue
            path = scope.GetPath().AppendChild(identifier(material_name, names))
            material = UsdShade.Material.Define(self.stage, path)
            shader = UsdShade.Shader.Define(self.stage, path.AppendChild("surface"))
            shader.CreateIdAttr("UsdPreviewSurface")
            shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(
                pxr.Gf.Vec3f(*(float(x) for x in rgba[:3])))
            shader.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(float(rgba[3]))
            shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.9)
            shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
            material.CreateSurfaceOutput().ConnectToSource(
                shader.ConnectableAPI(), "surface")
            subset = UsdGeom.Subset.Define(self.stage, mesh.GetPath().AppendChild(
                identifier(material_name, subsets)))
            subset.CreateElementTypeAttr(UsdGeom.Tokens.face)
            subset.CreateFamilyNameAttr("materialBind")
            subset.CreateIndicesAttr(pxr.Vt.IntArray.FromNumpy(faces))
            UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(material)
        UsdGeom.Subset.SetFamilyType(mesh, "materialBind", UsdGeom.Tokens.nonOverlapping)

    def _skeleton(self, mesh: Any, root_path: Any, taken: set[str]) -> list[Any]:
        pxr = self.pxr
        UsdSkel, Vt, Gf = pxr.UsdSkel, pxr.Vt, pxr.Gf
        names = list(self.header.names)
        skeleton = UsdSkel.Skeleton.Define(self.stage, root_path.AppendChild(
            identifier("skeleton", taken)))
        skeleton.CreateJointsAttr(Vt.TokenArray(["root"]))
        skeleton.CreateBindTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1)]))
        skeleton.CreateRestTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1)]))
        animation = UsdSkel.Animation.Define(self.stage, skeleton.GetPath().AppendChild(
            "weights"))
        animation.CreateBlendShapesAttr(Vt.TokenArray(names))
        animation.CreateBlendShapeWeightsAttr(Vt.FloatArray(len(names)))
        skel_binding = UsdSkel.BindingAPI.Apply(skeleton.GetPrim())
        skel_binding.CreateAnimationSourceRel().SetTargets([animation.GetPath()])
        binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
        binding.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
        binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1))
        binding.CreateJointIndicesPrimvar(constant=True, elementSize=1).Set(Vt.IntArray([0]))
        binding.CreateJointWeightsPrimvar(constant=True, elementSize=1).Set(
            Vt.FloatArray([1.0]))
        binding.CreateBlendShapesAttr(Vt.TokenArray(names))
        used: set[str] = set()
        shapes = [UsdSkel.BlendShape.Define(self.stage, mesh.GetPath().AppendChild(
            identifier(n, used))) for n in names]
        binding.CreateBlendShapeTargetsRel().SetTargets([b.GetPath() for b in shapes])
        return shapes

    def write(self, V: np.ndarray, names: tuple[str, ...], comments: tuple[str, ...]) -> None:
        start = self.count.add(V)
        pxr = self.pxr
        for k, Vk in enumerate(np.asarray(V, np.float64)):
            if self.shapes:
                self._shape(self.blend_shapes[start + k], Vk)
            else:
                time = pxr.Usd.TimeCode(start + k + 1)
                mesh = self.mesh_prim
                mesh.GetPointsAttr().Set(_vec3f(pxr, Vk), time)
                mesh.GetNormalsAttr().Set(_vec3f(pxr, self.surface.normals(Vk)), time)
                mesh.GetExtentAttr().Set(_extent(pxr, Vk), time)
        self.unsaved += V.size * 8  # float32 points and normals
        if self.kind != "usda" and self.unsaved >= SAVE_BYTES:
            self.layer.Save()  # the crate file appends the samples, which leave memory
            self.unsaved = 0

    def _shape(self, shape: Any, Vk: np.ndarray) -> None:
        pxr = self.pxr
        dV = Vk.astype(np.float32) - self.V0.astype(np.float32)
        dN = self.surface.normals(Vk) - self.N0
        moved = np.flatnonzero((dV != 0).any(axis=1))
        if len(moved) < len(dV):  # sparse: only the points the shape moves
            if not len(moved):
                moved = np.zeros(1, np.int64)  # a shape that moves nothing: one zero offset
            shape.CreatePointIndicesAttr(pxr.Vt.IntArray.FromNumpy(moved.astype(np.int32)))
            dV, dN = dV[moved], dN[moved]
        shape.CreateOffsetsAttr(_vec3f(pxr, dV))
        shape.CreateNormalOffsetsAttr(_vec3f(pxr, dN))

    def close(self) -> list[tuple[str, int]]:
        self.count.check()
        with usd_errors(Path(self.name), ConfigError):
            if not self.layer.Save():
                raise OSError(f"usd-core could not save {self.layer_path}")
        self.stage = self.mesh_prim = self.blend_shapes = None
        self.layer = None  # released: usd-core lets go of the scratch file
        try:
            if self.kind == "usdz":
                _usdz(self.fh, self.layer_path)
            else:
                with open(self.layer_path, "rb") as src:
                    shutil.copyfileobj(src, self.fh, _COPY_BYTES)
            size = self.fh.tell()
            self.fh.close()
        finally:
            shutil.rmtree(self.scratch, ignore_errors=True)
        return [(self.name, size)]

    def abort(self) -> None:
        self.stage = self.mesh_prim = self.blend_shapes = self.layer = None
        shutil.rmtree(self.scratch, ignore_errors=True)
        aborted(self.fh)


def _scratch_dir(fh: BinaryIO) -> str:
    """A scratch folder for the stage: beside ``fh`` when it is a file on disk (in the
    staging folder), else in the system's temporary folder."""
    where = getattr(fh, "name", None)
    parent = os.path.dirname(os.path.abspath(where)) if isinstance(where, (str, Path)) else None
    return tempfile.mkdtemp(prefix=".usd-part-", dir=parent)


def _usdz(fh: BinaryIO, layer_path: str) -> None:
    """Write the usdz package of the crate file ``layer_path`` into ``fh``: a zip of
    stored (uncompressed) files, each one's data 64-byte aligned (the usdz rules),
    streamed from the file."""
    size = os.path.getsize(layer_path)
    arcname = os.path.basename(layer_path)
    info = zipfile.ZipInfo(arcname, date_time=(1980, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_STORED
    info.file_size = size
    start = fh.tell()
    header = 30 + len(arcname.encode())
    pad = -(start + header + 4) % _USDZ_ALIGN
    # An unknown extra field (id 0x1986) of ``pad`` bytes puts the data on the boundary.
    info.extra = (0x1986).to_bytes(2, "little") + pad.to_bytes(2, "little") + b"\0" * pad
    out = _Unclosed(fh)
    try:
        with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED, allowZip64=True) as z:
            with z.open(info, "w", force_zip64=size > 0xFFFFFFFF) as dst, \
                    open(layer_path, "rb") as src:
                shutil.copyfileobj(src, dst, _COPY_BYTES)
    except Exception:
        if out.failed is not None:  # the write that failed, not zipfile's tidying after it
            raise out.failed from None
        raise


class _Unclosed:
    """``fh`` as zipfile sees it: closing the zip leaves the file open; after a call
    fails, every later one raises that same error (zipfile goes on writing its end
    records as it unwinds)."""

    def __init__(self, fh: BinaryIO) -> None:
        self.fh = fh
        self.failed: BaseException | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self.fh, name)

    def _call(self, method: str, *args: Any) -> Any:
        if self.failed is not None:
            raise self.failed
        try:
            return getattr(self.fh, method)(*args)
        except Exception as err:
            self.failed = err
            raise

    def write(self, data: Any) -> int:
        return self._call("write", data)

    def seek(self, *args: Any) -> int:
        return self._call("seek", *args)

    def tell(self) -> int:
        return self._call("tell")

    def flush(self) -> None:
        self._call("flush")

    def close(self) -> None:
        if self.failed is None:
            self.flush()


def usd_opener(kind: str):
    """The streaming writer (``open(new_file, header)``) of the format ``kind`` (``usd``,
    ``usdc``, ``usda`` or ``usdz``): ``<name><suffix>``."""

    def open_sink(new_file: NewFile, header: PoseHeader) -> Sink:
        name = f"{header.name}{SUFFIXES[kind]}"
        pxr_modules(f"--format {kind}", ConfigError)  # before a file is made
        fh = new_file(name)
        try:
            return _UsdSink(fh, name, header, kind)
        except BaseException:
            aborted(fh)
            raise

    open_sink.__name__ = f"{kind}_sink"
    return open_sink


def usd_files(kind: str):
    """The whole-file writer of the format ``kind`` (see :func:`usd_opener`)."""
    open_sink = usd_opener(kind)

    def files(poses: PoseSet) -> Iterator[tuple[str, bytes]]:
        return written_files(open_sink, poses)

    files.__name__ = f"{kind}_files"
    return files



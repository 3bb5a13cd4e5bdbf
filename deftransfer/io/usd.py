"""USD (``.usd``, ``.usdc``, ``.usda``, ``.usdz``): the target in every pose out, meshes
and poses in, through Pixar's own library (the optional extra ``usd``: usd-core, ``pxr``).

What is written (:func:`usd_sink`), one stage per result:

* the target mesh (``UsdGeomMesh``) in its file's polygons and vertex order, with its
  UVs (``primvars:st``, face-varying, indexed), its normals (the OBJ's own normal
  layout, face-varying, where it has ``vn`` records and the poses are a clip; else
  smooth vertex normals) and one ``UsdGeomSubset`` per material (family
  ``materialBind``) bound to a ``UsdPreviewSurface`` material of the ``.mtl``'s base
  colour (``Kd``, ``d``), as the glb writer carries them;
* for shapes (blendshapes, ``fps=None``), a ``UsdSkelBlendShape`` per pose, named as
  the pose (the prim name made a valid identifier; the binding's ``skel:blendShapes``
  keeps the name as given), its ``offsets`` and ``normalOffsets`` sparse
  (``pointIndices``) where the shape moves only part of the mesh, bound to the mesh by
  ``UsdSkelBindingAPI`` with a one-joint skeleton and a ``SkelAnimation`` of zero
  weights, all inside a ``SkelRoot`` (the stage's default prim);
* for a clip, the mesh's ``points`` (and normals, and extent) as time samples, pose
  ``k`` (from 1) at time code ``k``, ``timeCodesPerSecond`` = fps;
* the stage's ``upAxis`` and ``metersPerUnit`` from the target's file (a USD target's
  own; Y-up metres for OBJ and glb, whose conventions they are).

A clip is written to a scratch crate file saved every chunk of poses: a crate layer
saved again appends its new samples and lets the saved ones go, so memory stays flat in
the number of frames for ``usd``, ``usdc`` and ``usdz`` (a stored zip made here, the
crate file 64-byte aligned as the usdz rules say). A ``usda`` stage is text written
whole by usd-core, in memory.

The readers (:func:`read_usd`, :func:`usd_poses`) take every mesh of a stage's
default prim (else of the whole stage), in the stage's own frame (every prim's
transform applied) as one mesh of many parts named by prim, polygons fan-triangulated;
the poses are its blend shapes at full weight, else its ``points`` time samples.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import os
import shutil
import tempfile
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from .. import __version__
from ..errors import ConfigError, MeshError, PoseError, printable
from ..geometry import fan_corners, recomputed_normals, vertex_normals
from ..mesh import Mesh, Parts, PoseHeader, PoseSet
from .frames import ArrayFrames, Frames
from .input_files import file_sha256, open_input
from .sinks import Counter, NewFile, Sink, aborted, written_files

#: The file suffixes of USD, by format name (``usd`` is a crate, binary, file).
SUFFIXES = {"usd": ".usd", "usdc": ".usdc", "usda": ".usda", "usdz": ".usdz"}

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

_INSTALL = "install the extra: pip install 'deftransfer[usd]' (usd-core)"


def pxr_modules(what: str, error: type[Exception] = ConfigError) -> Any:
    """``pxr`` (usd-core), imported on first use: it is an optional extra.

    Raises
    ------
    ConfigError (or ``error``)
        usd-core is not installed.
    """
    try:
        import pxr.Gf  # noqa: F401
        import pxr.Sdf  # noqa: F401
        import pxr.Tf  # noqa: F401
        import pxr.Usd  # noqa: F401
        import pxr.UsdGeom  # noqa: F401
        import pxr.UsdShade  # noqa: F401
        import pxr.UsdSkel  # noqa: F401
        import pxr.Vt  # noqa: F401
    except ImportError as err:
        raise error(f"{what} needs usd-core, which is not installed: {_INSTALL}") from err
    return pxr


# --------------------------------------------------------------------------------------
# Writing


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
    with _usd_errors(mesh.path, MeshError):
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
        with _usd_errors(Path(self.name), ConfigError):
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


# --------------------------------------------------------------------------------------
# Reading


@contextlib.contextmanager
def _usd_errors(path: Path, error: type[Exception]) -> Iterator[None]:
    """usd-core's errors (``Tf.ErrorException``) as ``error`` naming ``path``."""
    pxr = pxr_modules("reading USD", error)
    try:
        yield
    except pxr.Tf.ErrorException as err:
        first = str(err).strip().splitlines()
        why = next((ln.strip() for ln in first if ln.strip() and "Error in" not in ln),
                   "usd-core could not read it")
        raise error(f"{path}: not a readable USD file ({printable(why)[:200]})") from err


@dataclasses.dataclass(frozen=True)
class _StageMesh:
    """One mesh prim of a stage: its name, world transform, polygons, rest points."""

    prim: Any
    name: str
    M: np.ndarray
    sizes: np.ndarray
    corners: np.ndarray
    points: np.ndarray


def _world(M: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Points X (k, 3) moved by the row-vector matrix M (4, 4) (USD's convention)."""
    return X @ M[:3, :3] + M[3, :3]


def _open_stage(path: Path, error: type[Exception]) -> Any:
    pxr = pxr_modules(f"{path}: reading USD", error)
    with open_input(path, error, "USD", limited=False) as fh:
        head = fh.read(8)
    if not head:
        raise error(f"{path}: the file is empty (0 bytes); export it again")
    with _usd_errors(path, error):
        stage = pxr.Usd.Stage.Open(str(path))
    if stage is None:
        raise error(f"{path}: not a readable USD file; export it again")
    return stage


def _stage_meshes(stage: Any, path: Path, error: type[Exception]) -> list[_StageMesh]:
    pxr = pxr_modules("reading USD", error)
    UsdGeom = pxr.UsdGeom
    root = stage.GetDefaultPrim() or stage.GetPseudoRoot()
    cache = UsdGeom.XformCache(pxr.Usd.TimeCode.Default())
    found = []
    for prim in pxr.Usd.PrimRange(root):
        if not prim.IsA(UsdGeom.Mesh):
            continue
        if UsdGeom.Imageable(prim).ComputePurpose() in (UsdGeom.Tokens.guide,
                                                        UsdGeom.Tokens.proxy):
            continue
        mesh = UsdGeom.Mesh(prim)
        points = _rest_points(mesh.GetPointsAttr())
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], np.int64)
        corners = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], np.int64)
        where = f"{path}: {prim.GetPath()}"
        if points is None or not len(points):
            continue
        if (counts < 3).any() or counts.sum() != len(corners):
            raise error(f"{where}: its faceVertexCounts ({int(counts.sum())} corners) do not "
                        f"fit its {len(corners)} faceVertexIndices; export it again")
        if len(corners) and (corners.min() < 0 or corners.max() >= len(points)):
            raise error(f"{where}: a face vertex index is out of range of its "
                        f"{len(points)} points")
        M = np.array(cache.GetLocalToWorldTransform(prim), np.float64)
        if UsdGeom.Tokens.leftHanded == mesh.GetOrientationAttr().Get():
            corners = _reversed_polygons(counts, corners)
        if np.linalg.det(M[:3, :3]) < 0:
            corners = _reversed_polygons(counts, corners)
        found.append(_StageMesh(prim, prim.GetName(), M, counts, corners, points))
    if not found:
        raise error(f"{path}: the stage has no mesh (no UsdGeomMesh prim with points"
                    f"{' under its default prim ' + str(root.GetPath()) if root else ''}); "
                    "export the object as a mesh")
    return found


def _reversed_polygons(counts: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Every polygon's corners in the opposite order (its first corner kept first)."""
    offsets = np.r_[0, np.cumsum(counts)[:-1]]
    within = np.arange(len(corners)) - np.repeat(offsets, counts)
    flipped = np.where(within == 0, 0, np.repeat(counts, counts) - within)
    return corners[np.repeat(offsets, counts) + flipped]


def _rest_points(attr: Any) -> np.ndarray | None:
    """The points at the default time, else at the first time sample."""
    value = attr.Get()
    if value is None:
        times = attr.GetTimeSamples()
        value = attr.Get(times[0]) if times else None
    return None if value is None else np.asarray(value, np.float64).reshape(-1, 3)


def _joined(parts: list[_StageMesh], path: Path) -> Mesh:
    V, F, part_of, offset = [], [], [], 0
    names = tuple(dict.fromkeys(p.name for p in parts))
    for p in parts:
        V.append(_world(p.M, p.points))
        _, tri = fan_corners(p.sizes)
        F.append(p.corners[tri] + offset)
        part_of.append(np.full(len(tri), names.index(p.name)))
        offset += len(p.points)
    F_all = (np.concatenate(F) if F else np.zeros((0, 3))).astype(np.int64)
    return Mesh(np.concatenate(V), F_all, path=path,
                faces_digest=hashlib.sha1(F_all.astype("<i8").tobytes()).hexdigest(),
                sha256=file_sha256(path, MeshError, "USD"),
                parts=Parts(names, np.concatenate(part_of), kind="mesh")
                if len(parts) > 1 else None)


def read_usd(path: str | os.PathLike) -> Mesh:
    """The meshes of a USD stage as one mesh (a source or target reference).

    Every ``UsdGeomMesh`` under the stage's default prim (else the whole stage; guides
    and proxies left out) is taken in the stage's frame (its transform composed from
    the root), polygons fan-triangulated, its points (at the default time, else the
    first time sample) after those of the meshes before it; several meshes are the
    mesh's parts, named by prim.

    Raises
    ------
    MeshError
        Not a USD file usd-core can read, empty, no mesh, or a mesh whose faces do not
        fit its points.
    """
    path = Path(path)
    stage = _open_stage(path, MeshError)
    return _joined(_stage_meshes(stage, path, MeshError), path)


def reread_usd(path: str | os.PathLike, *, V: np.ndarray, F: np.ndarray, sha256: str,
               layout: Any = None) -> Mesh | None:
    """The mesh of an unchanged USD file read before, else None (it changed)."""
    if file_sha256(Path(path), MeshError, "USD") != sha256:
        return None
    mesh = read_usd(path)
    same = mesh.V.shape == np.shape(V) and np.array_equal(mesh.F, F)
    return mesh if same and np.array_equal(mesh.V, V) else None


def usd_poses(path: Path, reference: Mesh) -> tuple[list[str], Frames]:
    """The poses of a USD file, of ``reference`` (the same meshes, in the same order):
    its blend shapes at full weight (named as bound, ``skel:blendShapes``), else the
    time samples of its points (``<stem>-0001``, ...), in the stage's frame.

    Raises
    ------
    PoseError
        No blend shapes nor time samples, a blend shape that does not fit its mesh, or a
        stage whose meshes are not the reference's.
    """
    path = Path(path)
    stage = _open_stage(path, PoseError)
    parts = _stage_meshes(stage, path, PoseError)
    n = sum(len(p.points) for p in parts)
    where = f" ({reference.path.name})" if reference.path else ""
    if n != len(reference.V):
        raise PoseError(f"{path}: its meshes have {n} points, the source reference{where} has "
                        f"{len(reference.V)}; the poses must be of the reference mesh")
    V0 = np.concatenate([_world(p.M, p.points) for p in parts])
    diag = float(np.linalg.norm(np.ptp(reference.V, axis=0))) or 1.0
    if np.abs(V0 - reference.V).max() > 1e-5 * diag:
        raise PoseError(f"{path}: its rest points are not the source reference's{where} "
                        "(compared in the stage's frame, every transform applied); give the "
                        "USD file itself as the reference")
    names, V = _blend_shape_poses(parts, path, V0)
    V = ArrayFrames(V)
    if not names:
        names, V = _time_sample_poses(stage, parts, path, V0)
    if not names:
        raise PoseError(f"{path}: has no blend shapes and no time samples of its points; "
                        "there are no poses in it")
    return names, V


def _blend_shape_poses(parts: list[_StageMesh], path: Path,
                       V0: np.ndarray) -> tuple[list[str], np.ndarray]:
    pxr = pxr_modules("reading USD", PoseError)
    UsdSkel = pxr.UsdSkel
    shapes: list[tuple[str, int, np.ndarray, np.ndarray | None, str]] = []
    offset = 0
    for p in parts:
        binding = UsdSkel.BindingAPI(p.prim)
        if p.prim.HasAPI(UsdSkel.BindingAPI):
            tokens = list(binding.GetBlendShapesAttr().Get() or [])
            targets = binding.GetBlendShapeTargetsRel().GetTargets()
            if len(tokens) != len(targets):
                raise PoseError(f"{path}: {p.prim.GetPath()} names {len(tokens)} blend shapes "
                                f"(skel:blendShapes) and binds {len(targets)} "
                                "(skel:blendShapeTargets); export it again")
            for token, target in zip(tokens, targets, strict=True):
                shape = UsdSkel.BlendShape(p.prim.GetStage().GetPrimAtPath(target))
                where = f"{path}: blend shape {target}"
                if not shape:
                    raise PoseError(f"{where} is not a BlendShape prim; export it again")
                offsets = np.asarray(shape.GetOffsetsAttr().Get() or [], np.float64)
                offsets = offsets.reshape(-1, 3)
                indices = shape.GetPointIndicesAttr().Get()
                idx = None if indices is None else np.asarray(indices, np.int64)
                if idx is None and len(offsets) != len(p.points):
                    raise PoseError(f"{where}: has {len(offsets)} offsets for a mesh of "
                                    f"{len(p.points)} points (a blend shape of another "
                                    "topology); export it again")
                if idx is not None and (len(idx) != len(offsets) or (len(idx) and (
                        idx.min() < 0 or idx.max() >= len(p.points)))):
                    raise PoseError(f"{where}: its pointIndices do not fit the mesh's "
                                    f"{len(p.points)} points (a blend shape of another "
                                    "topology); export it again")
                shapes.append((str(token), offset, offsets, idx, p.name))
        offset += len(p.points)
    names = list(dict.fromkeys(s[0] for s in shapes))
    V = np.repeat(V0[None], len(names), axis=0)
    matrix = {p.name: p.M for p in parts}
    for token, at, offsets, idx, part in shapes:
        k = names.index(token)
        rows = np.arange(len(offsets)) if idx is None else idx
        V[k, at + rows] += offsets @ matrix[part][:3, :3]
    return names, V


def _time_sample_poses(stage: Any, parts: list[_StageMesh], path: Path,
                       V0: np.ndarray) -> tuple[list[str], Frames]:
    times = sorted({t for p in parts for t in p.prim.GetAttribute("points").GetTimeSamples()})
    if not times:
        return [], ArrayFrames(np.zeros((0,) + V0.shape))
    frames = _TimeSamples(stage, parts, path, times, len(V0))
    return [f"{path.stem}-{k + 1:04d}" for k in range(len(times))], frames


class _TimeSamples(Frames):
    """The points' time samples of a stage's meshes, read a chunk of frames at a time
    (the stage stays open; a crate file reads its samples on demand)."""

    def __init__(self, stage: Any, parts: list[_StageMesh], path: Path, times: list[float],
                 n: int) -> None:
        super().__init__(len(times), n)
        self.stage, self.parts, self.path, self.times = stage, parts, path, times

    def _read(self, start: int, stop: int) -> np.ndarray:
        V = np.empty((stop - start, self._n, 3))
        offset = 0
        for p in self.parts:
            attr = p.prim.GetAttribute("points")
            for k, t in enumerate(self.times[start:stop]):
                X = np.asarray(attr.Get(t), np.float64).reshape(-1, 3)
                if len(X) != len(p.points):
                    raise PoseError(f"{self.path}: {p.prim.GetPath()} has {len(X)} points at "
                                    f"time {t:g}, {len(p.points)} at rest; a clip must keep "
                                    "its topology")
                V[k, offset : offset + len(X)] = _world(p.M, X)
            offset += len(p.points)
        return V

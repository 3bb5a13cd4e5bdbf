"""USD in: every mesh of a stage's default prim as one mesh of many parts, and its
poses (see :mod:`deftransfer.io.usd`)."""

from __future__ import annotations

import dataclasses
import hashlib
import os
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import MeshError, PoseError
from ...geometry import fan_corners
from ...mesh import Mesh, Parts
from ..frames import ArrayFrames, Frames
from ..input_files import file_sha256, open_input, reread_unchanged
from .library import pxr_modules, usd_errors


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
    with usd_errors(path, error):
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
    return reread_unchanged(path, read_usd, V=V, F=F, sha256=sha256, what="USD",
                            error=MeshError)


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

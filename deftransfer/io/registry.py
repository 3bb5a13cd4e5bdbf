"""The table of result and pose file formats, by name.

A format is one module of this package with a writer, that turns the
transferred poses (a :class:`~deftransfer.mesh.PoseSet`) into files, a streaming
writer (an opener, :mod:`deftransfer.io.sinks`) that writes them a chunk of poses
at a time, and/or a reader, that turns a pose file into named poses of a
reference :class:`~deftransfer.mesh.Mesh`, read lazily
(:class:`~deftransfer.io.frames.Frames`). This module lists those modules in
:data:`FORMATS` (trimesh's ``exchange`` shape), each imported when one of its functions
is first called (a command imports only the formats it reads or writes): the format
modules know nothing of it, and the pipeline and the CLI only look formats up here.
Adding a format is adding its module and a row to :data:`FORMATS`.

Examples
--------
>>> [f.name for f in output_formats("glb,obj")]
['glb', 'obj']
>>> pose_format("walk/frame_01.pc2").name
'pc2'
>>> mesh_format("face.GLB").name, mesh_format("face.obj").name
('glb', 'obj')
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, MeshError, quoted
from ..mesh import Mesh, PoseHeader, PoseSet
from .frames import Frames
from .sinks import NewFile, Opener

#: ``writer(poses)`` yields ``(file name, bytes)`` for every file of a result.
Writer = Callable[[PoseSet], Iterator[tuple[str, bytes]]]
#: ``reader(path, reference)`` returns the pose names and the (P, n, 3) poses, as an
#: array or lazy :class:`~deftransfer.io.frames.Frames` (``np.asarray`` reads them all).
Reader = Callable[[Path, Mesh], tuple[list[str], "np.ndarray | Frames"]]
#: ``mesh_reader(path)`` returns the file's mesh (a source or target reference).
MeshReader = Callable[[Path], Mesh]
#: ``mesh_rereader(path, V=, F=, sha256=, layout=)``: the mesh read before from an
#: unchanged file (its layout for writing results), or None if the file changed.
MeshRereader = Callable[..., Mesh | None]


@dataclasses.dataclass(frozen=True)
class Format:
    """A file format: its name, file suffix, and a writer and/or a reader (of poses, and
    of meshes: references).

    ``open`` is the streaming writer (``open(new_file, header) -> Sink``, see
    :mod:`deftransfer.io.sinks`); a format registered with only ``write`` is streamed
    by collecting its poses (:func:`opener`). ``objects`` names a file's meshes that
    ``read_mesh(path, object=NAME)`` can read alone; ``facts`` says what a file holds
    besides its mesh (``deftransfer inspect``): both take ``(path)``, ``read_mesh`` and
    ``facts`` also ``object=``.
    """

    name: str
    suffix: str
    description: str
    write: Writer | None = None
    read: Reader | None = None
    read_mesh: MeshReader | None = None
    reread_mesh: MeshRereader | None = None
    open: Opener | None = None
    objects: Callable[[Path], tuple[str, ...]] | None = None
    facts: Callable[..., list[str]] | None = None
    #: Its poses are its reference's own shape keys (glb morph targets, USD and FBX blend
    #: shapes): without poses given, a source reference of this format gives them.
    shape_keys: bool = False
    #: The optional module it needs (an extra) and the extra's name: a format named for
    #: results is refused at once, with the fix, where the module is not installed.
    requires: tuple[str, str] | None = None


class _Later:
    """The format module ``name`` of this package, imported when one of its functions is
    first called (``obj.read_obj(path)``): a command imports only the formats it reads
    or writes. ``later(function, *args)`` stands for ``function(*args)``, a factory's
    product, made at the first call too."""

    def __init__(self, name: str) -> None:
        self._name = name

    def __getattr__(self, function: str) -> Callable[..., Any]:
        return self.later(function)

    def later(self, function: str, *args: Any) -> Callable[..., Any]:
        made: list[Callable[..., Any]] = []

        def call(*a: Any, **k: Any) -> Any:
            if not made:
                found = getattr(importlib.import_module(f".{self._name}", __package__), function)
                made.append(found(*args) if args else found)
            return made[0](*a, **k)

        call.__qualname__ = call.__name__ = f"{self._name}.{function}"
        return call


fbx, gltf, npz, obj, pointcache, usd = map(_Later, ("fbx", "gltf", "npz", "obj", "pointcache",
                                                  "usd"))

#: Format of results and pose files when none is named.
DEFAULT_FORMAT = "obj"

#: Every format, by name.
FORMATS: dict[str, Format] = {fmt.name: fmt for fmt in (
    Format(name="obj", suffix=".obj", description="one Wavefront OBJ file per pose, in the "
           "target file's layout (materials, UVs, groups kept; normals recomputed)",
           write=obj.obj_files, read=obj.obj_poses, read_mesh=obj.read_obj,
           reread_mesh=obj.reread_obj, open=obj.obj_sink, facts=obj.obj_facts),
    Format(name="glb", suffix=".glb", description="one binary glTF 2.0 file: the target with a "
           "morph target per pose (named after it) and, for a sequence, a weights animation",
           write=gltf.glb_files, read=gltf.gltf_poses, read_mesh=gltf.read_gltf,
           reread_mesh=gltf.reread_gltf, open=gltf.glb_sink, objects=gltf.gltf_objects,
           facts=gltf.gltf_facts, shape_keys=True),
    Format(name="gltf", suffix=".gltf", description="glTF 2.0 JSON with its .bin buffers or "
           "data: URIs (read only: results are written as glb)", read=gltf.gltf_poses,
           read_mesh=gltf.read_gltf, reread_mesh=gltf.reread_gltf, objects=gltf.gltf_objects,
           facts=gltf.gltf_facts),
    Format(name="npz", suffix=".npz", description="a NumPy archive: poses (P, n, 3), names "
           "(P,), F, fps", write=npz.npz_files, read=npz.npz_poses, open=npz.npz_sink),
    Format(name="pc2", suffix=".pc2", description="a PC2 point cache of the sequence "
           "(Blender: Mesh Cache modifier, frame start 1)", write=pointcache.pc2_files,
           read=pointcache.pc2_poses, open=pointcache.pc2_sink),
    Format(name="mdd", suffix=".mdd", description="an MDD point cache of the sequence "
           "(Blender: Mesh Cache modifier or the MDD importer)", write=pointcache.mdd_files,
           read=pointcache.mdd_poses, open=pointcache.mdd_sink),
    *(Format(name=kind, suffix=suffix, description=description, write=usd.later("usd_files", kind),
             read=usd.usd_poses, read_mesh=usd.read_usd, reread_mesh=usd.reread_usd,
             open=usd.later("usd_opener", kind), shape_keys=True, requires=("pxr", "usd"))
      for kind, suffix, description in (
        ("usd", ".usd", "a USD stage (crate): the target, a UsdSkel blend shape per pose for "
         "shapes, else its points' time samples at --fps (extra: usd)"),
        ("usdc", ".usdc", "as usd, with the crate suffix"),
        ("usda", ".usda", "as usd, as text (written in memory)"),
        ("usdz", ".usdz", "as usd, packed as usdz (RealityKit, visionOS)"))),
    Format(name="fbx", suffix=".fbx", description="FBX, read only: its meshes (Y-up metres) "
           "and blend shape channels as poses (extra: fbx)", read=fbx.fbx_poses,
           read_mesh=fbx.read_fbx, reread_mesh=fbx.reread_fbx, shape_keys=True,
           requires=("ufbx", "fbx")),
)}


class _Collected:
    """The sink of a format with only a whole-file writer: it keeps the poses and
    writes them all on ``close`` (memory grows with them)."""

    def __init__(self, write: Writer, new_file: NewFile, header: PoseHeader) -> None:
        self.write_all, self.new_file, self.header = write, new_file, header
        self.blocks: list[np.ndarray] = []

    def write(self, V: np.ndarray, names: tuple[str, ...], comments: tuple[str, ...]) -> None:
        self.blocks.append(np.array(V))

    def close(self) -> list[tuple[str, int]]:
        h = self.header
        V = np.concatenate(self.blocks) if self.blocks else np.empty((0, *h.mesh.V.shape))
        poses = PoseSet(mesh=h.mesh, V_poses=V, names=h.names, comments=h.comments,
                        name=h.name, fps=h.fps)
        written = []
        for name, data in self.write_all(poses):
            with self.new_file(name) as fh:
                fh.write(data)
            written.append((name, len(data)))
        return written

    def abort(self) -> None:
        self.blocks.clear()


def opener(fmt: Format) -> Opener:
    """The streaming writer of ``fmt``: its own, or one made of its whole-file writer."""
    if fmt.open is not None:
        return fmt.open
    if fmt.write is None:
        raise ConfigError(f"format {fmt.name} writes no results", parameter="formats")
    return lambda new_file, header: _Collected(fmt.write, new_file, header)


def register(fmt: Format) -> Format:
    """Add ``fmt`` to :data:`FORMATS`, for a format defined outside deftransfer (a later
    registration of a name replaces it)."""
    FORMATS[fmt.name] = fmt
    return fmt


def output_format(name: str) -> Format:
    """The format called ``name`` that can write results.

    Raises
    ------
    ConfigError
        No format of that name writes results.
    """
    fmt = FORMATS.get(name.strip().lower())
    if fmt is None or fmt.write is None:
        known = ", ".join(sorted((n for n, f in FORMATS.items() if f.write is not None),
                                 key=lambda n: (n != DEFAULT_FORMAT, n)))
        what = ("unknown output format" if fmt is None else "deftransfer reads, but does "
                "not write, the format")
        raise ConfigError(f"{what} {quoted(name)}; choose from {known}", parameter="formats")
    if fmt.requires is not None and importlib.util.find_spec(fmt.requires[0]) is None:
        raise ConfigError(f"format {fmt.name} needs the extra {fmt.requires[1]}, which is not "
                          f"installed: pip install 'deftransfer[{fmt.requires[1]}]'",
                          parameter="formats")
    return fmt


def pose_format(path: str | Path) -> Format:
    """The format that reads the pose file ``path``, by its suffix (OBJ for any other)."""
    return _reader_of(path, "read")


def mesh_format(path: str | Path) -> Format:
    """The format that reads the mesh file ``path``, by its suffix (OBJ for any other)."""
    return _reader_of(path, "read_mesh")


def _reader_of(path: str | Path, reader: str) -> Format:
    """The format of ``path``'s suffix that has ``reader``, else the default (OBJ)."""
    suffix = Path(path).suffix.lower()
    for fmt in FORMATS.values():
        if getattr(fmt, reader) is not None and fmt.suffix == suffix:
            return fmt
    return FORMATS[DEFAULT_FORMAT]


def read_mesh(path: str | os.PathLike, object: str | None = None) -> Mesh:
    """The mesh of a reference file (OBJ, or glTF: see :func:`mesh_format`); with
    ``object``, only its mesh (or node) of that name.

    Raises
    ------
    MeshError
        The file cannot be read as a mesh of its format, has no object of that name, or
        its format names none.
    """
    fmt = mesh_format(path)
    if object is None:
        return fmt.read_mesh(Path(path))
    if fmt.objects is None:
        raise MeshError(f"{path}: a {fmt.name} file is one mesh; object: (--object) picks a "
                        "mesh of a glTF scene")
    return fmt.read_mesh(Path(path), object=object)


def mesh_objects(path: str | os.PathLike) -> tuple[str, ...]:
    """The names of the meshes (and mesh nodes) of a file that ``read_mesh(path,
    object=NAME)`` reads alone (none for a format of one mesh).

    Raises
    ------
    MeshError
        The file cannot be read.
    """
    fmt = mesh_format(path)
    return () if fmt.objects is None else fmt.objects(Path(path))


def mesh_facts(path: str | os.PathLike, object: str | None = None) -> list[str]:
    """What a mesh file holds besides the mesh read (its format's phrases).

    Raises
    ------
    MeshError
        The file cannot be read.
    """
    fmt = mesh_format(path)
    return [] if fmt.facts is None else fmt.facts(Path(path), object=object)


def reread_mesh(path: str | os.PathLike, **known) -> Mesh | None:
    """The mesh of a reference file read before (``V``, ``F``, ``sha256``, ``layout``
    from then), if the file is unchanged; None if it changed.

    Raises
    ------
    MeshError
        The file cannot be read.
    """
    return mesh_format(path).reread_mesh(Path(path), **known)


def output_formats(names: str | Sequence[str] | None) -> tuple[Format, ...]:
    """The formats named in ``names`` (a list, comma-separated, or both), each once.

    None or empty gives the default (OBJ).

    Raises
    ------
    ConfigError
        An unknown format.
    """
    if names is None:
        names = [DEFAULT_FORMAT]
    if isinstance(names, str):
        names = [names]
    if not isinstance(names, Sequence) or not all(isinstance(n, str) for n in names):
        raise ConfigError(f"formats: expected format names like 'obj,glb', found {quoted(names)}",
                          parameter="formats")
    split = [n for item in names for n in item.split(",") if n.strip()]
    return tuple(dict.fromkeys(output_format(n) for n in split or [DEFAULT_FORMAT]))

"""FBX in (``.fbx``, read only): the meshes of a file as one mesh of parts, and their
blend shape channels as poses, through the ufbx reader (the optional extra ``fbx``).

ufbx is a native (C) library, and its Python bindings (0.0.5) are young: they have
crashed the interpreter while freeing a scene. So the file is read in a child process
(:mod:`.fbx_scene`, which imports only numpy and ufbx) that hands its arrays back in an
``.npz`` file; a crash there is a one-line :class:`~deftransfer.errors.MeshError` here,
never the end of this process.

What is read: every mesh node, in the file's scene order, in the scene's world frame
converted to Y-up, right-handed metres (node transforms, geometric transforms and the
file's unit scale applied: what Blender's OBJ export of the same objects gives, times
the scene's unit scale); polygons fan-triangulated (points and lines dropped); several
mesh nodes are the mesh's parts, named after the nodes. The poses are the blend shape
channels, each at full weight (its in-between shapes are not used), named after the
channel. Materials, UVs, normals, skins and animation are not read.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from ..errors import MeshError, PoseError, printable
from ..geometry import fan_corners
from ..mesh import Mesh, Parts
from .frames import ArrayFrames, Frames
from .input_files import file_sha256, open_input, reread_unchanged

#: Seconds a child process may take to read one FBX file.
READ_TIMEOUT = 600

READER_SCRIPT = Path(__file__).with_name("fbx_scene.py")


#: The arrays of the files read last, by (path, size, modification time): a command
#: reads a reference more than once (its mesh, its poses, a check it is unchanged).
READ_CACHE: dict[tuple, dict[str, np.ndarray]] = {}


def _scene_arrays(path: Path, error: type[Exception]) -> dict[str, np.ndarray]:
    """The arrays :mod:`.fbx_scene` reads from ``path``, in a child process (once for an
    unchanged file)."""
    try:
        st = os.stat(path)
        key = (os.path.abspath(path), st.st_size, st.st_mtime_ns)
    except OSError:
        key = None
    if key in READ_CACHE:
        return READ_CACHE[key]
    arrays = _child_arrays(path, error)
    if key is not None:
        while len(READ_CACHE) >= 4:
            READ_CACHE.pop(next(iter(READ_CACHE)))
        READ_CACHE[key] = arrays
    return arrays


def _child_arrays(path: Path, error: type[Exception]) -> dict[str, np.ndarray]:
    if importlib.util.find_spec("ufbx") is None:
        raise error(f"{path}: reading FBX needs ufbx, which is not installed: install the "
                    "extra: pip install 'deftransfer[fbx]'")
    with open_input(path, error, "FBX") as fh:
        if not fh.read(1):
            raise error(f"{path}: the file is empty (0 bytes); export it again")
    with tempfile.TemporaryDirectory(prefix="deftransfer-fbx-") as tmp:
        out = os.path.join(tmp, "scene.npz")
        try:
            done = subprocess.run([sys.executable, str(READER_SCRIPT), str(path), out],
                                  capture_output=True, text=True, timeout=READ_TIMEOUT,
                                  check=False, stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired as err:
            raise error(f"{path}: ufbx took more than {READ_TIMEOUT} s to read it; "
                        "export it again") from err
        if done.returncode == 2:
            why = (done.stderr.strip().splitlines() or ["ufbx could not read it"])[-1]
            raise error(f"{path}: not a readable FBX file ({printable(why)[:200]}); "
                        "export it again")
        if done.returncode != 0 or not os.path.exists(out):
            how = (f"signal {-done.returncode}" if done.returncode < 0
                   else f"exit status {done.returncode}")
            raise error(f"{path}: the FBX reader (ufbx) crashed on it ({how}); export it "
                        "again, or as glb or USD")
        with np.load(out) as z:
            return {k: z[k] for k in z.files}


def _nodes(path: Path, error: type[Exception]) -> list[dict[str, np.ndarray]]:
    arrays = _scene_arrays(path, error)
    nodes = [{key: arrays[f"{k}_{key}"] for key in
              ("name", "V", "sizes", "corners", "shape_names", "shapes")}
             for k in range(int(arrays["count"]))]
    nodes = [n for n in nodes if len(n["sizes"])]
    if not nodes:
        raise error(f"{path}: has no geometry (no mesh node with faces); export the "
                    "objects as meshes")
    return nodes


def read_fbx(path: str | os.PathLike) -> Mesh:
    """The meshes of an FBX file as one mesh (a source or target reference), in Y-up
    metres, node transforms and unit scale applied; several are its parts, by node.

    Raises
    ------
    MeshError
        ufbx is not installed, the file is empty, damaged or has no mesh, or the reader
        crashed on it.
    """
    path = Path(path)
    nodes = _nodes(path, MeshError)
    V, F, part_of, offset = [], [], [], 0
    names = tuple(dict.fromkeys(str(n["name"]) for n in nodes))
    for n in nodes:
        _, tri = fan_corners(n["sizes"])
        F.append(n["corners"][tri] + offset)
        V.append(n["V"])
        part_of.append(np.full(len(tri), names.index(str(n["name"]))))
        offset += len(n["V"])
    F_all = np.concatenate(F).astype(np.int64)
    return Mesh(np.concatenate(V), F_all, path=path,
                faces_digest=hashlib.sha1(F_all.astype("<i8").tobytes()).hexdigest(),
                sha256=file_sha256(path, MeshError, "FBX"),
                parts=Parts(names, np.concatenate(part_of), kind="object")
                if len(nodes) > 1 else None)


def reread_fbx(path: str | os.PathLike, *, V: np.ndarray, F: np.ndarray, sha256: str,
               layout=None) -> Mesh | None:
    """The mesh of an unchanged FBX file read before, else None (it changed)."""
    return reread_unchanged(path, read_fbx, V=V, F=F, sha256=sha256, what="FBX",
                            error=MeshError)


def fbx_poses(path: Path, reference: Mesh) -> tuple[list[str], Frames]:
    """The blend shape channels of an FBX file at full weight, as poses of ``reference``
    (the same meshes in the same order), named after the channels.

    Raises
    ------
    PoseError
        No blend shapes, or meshes that are not the reference's.
    """
    path = Path(path)
    nodes = _nodes(path, PoseError)
    n = sum(len(x["V"]) for x in nodes)
    where = f" ({reference.path.name})" if reference.path else ""
    if n != len(reference.V):
        raise PoseError(f"{path}: its meshes have {n} vertices, the source reference{where} "
                        f"has {len(reference.V)}; the poses must be of the reference mesh")
    V0 = np.concatenate([x["V"] for x in nodes])
    diag = float(np.linalg.norm(np.ptp(reference.V, axis=0))) or 1.0
    if np.abs(V0 - reference.V).max() > 1e-5 * diag:
        raise PoseError(f"{path}: its rest vertices are not the source reference's{where} "
                        "(compared in Y-up metres, node transforms applied); give the FBX "
                        "file itself as the reference")
    names = list(dict.fromkeys(str(s) for x in nodes for s in x["shape_names"]))
    if not names:
        raise PoseError(f"{path}: has no blend shapes (shape keys); there are no poses in it")
    V = np.repeat(V0[None], len(names), axis=0)
    offset = 0
    for x in nodes:
        for s, shape in zip(x["shape_names"], x["shapes"], strict=True):
            V[names.index(str(s)), offset : offset + len(x["V"])] = shape
        offset += len(x["V"])
    return names, ArrayFrames(V)

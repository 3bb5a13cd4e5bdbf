"""The mesh every format reads into and writes from, and the poses every writer gets.

:class:`Mesh` is plain arrays, ``V (n, 3)`` and ``F (m, 3)``, with where it came
from. A mesh read from an OBJ file also keeps the file's layout
(:class:`ObjLayout`: its polygons, corner normals and lines, from which the
``vt`` records and materials are read on demand), so results are written in it;
a mesh made from arrays, or read from a format without one, has none and is
treated as one triangle per polygon without normals.

Nothing here reads or writes files: that is :mod:`deftransfer.io`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from .errors import ConfigError, quoted
from .settings import DEFAULT_FPS


@dataclasses.dataclass(frozen=True, eq=False)
class ObjLayout:
    """How an OBJ file wrote a mesh: the template its results are written into.

    A writer replaces the ``v`` (and ``vn``) lines and keeps everything else
    (faces as written, ``vt``, materials, groups, comments, line endings).

    Attributes
    ----------
    polygon_sizes : (p,) int64 array
        Corner count of every polygon (``f`` line), in file order.
    polygon_of_triangle : (m,) int64 array
        For each triangle of the mesh, the polygon it was fanned from.
    corner_vn : (c,) int64 array
        Normal record of every polygon corner (0-based, -1 where none is given),
        ``c = polygon_sizes.sum()``.
    lines : (k,) object array of bytes
        Every line of the file, without its ``\\n`` (a ``\\r`` is kept).
    v_lines : (n,) int64 array
        Index in ``lines`` of every ``v`` record, in file order.
    vn_lines : (n_normals,) int64 array
        Index in ``lines`` of every ``vn`` record, in file order.
    crlf : bool
        True if the file's lines end in ``\\r\\n``.
    """

    polygon_sizes: np.ndarray
    polygon_of_triangle: np.ndarray
    corner_vn: np.ndarray
    lines: np.ndarray = dataclasses.field(repr=False)
    v_lines: np.ndarray = dataclasses.field(repr=False)
    vn_lines: np.ndarray = dataclasses.field(repr=False)
    crlf: bool = False


@dataclasses.dataclass(frozen=True, eq=False)
class Parts:
    """The named parts of a mesh: a name for every triangle, as the file gave them.

    What a part is depends on the format: an OBJ file's objects (``o``), groups
    (``g``) or materials (``usemtl``), a glTF scene's meshes or primitives, a
    Blender object. A named part may hold several connected pieces (the ICT head's
    ``M_Teeth`` holds 32 teeth), and one connected surface may span several
    parts (its face and back of the head): the method works on connected pieces
    and uses the names to report and to pair them.

    Attributes
    ----------
    names : tuple of str
        The parts' names, in order of first use ("" for triangles the file names
        no part for).
    of_triangle : (m,) int64 array
        Index into ``names`` of every triangle's part.
    kind : str
        What the names name: "object", "group", "material", "mesh", "primitive"...

    Raises
    ------
    ValueError
        An index out of range of ``names``.

    Examples
    --------
    >>> parts = Parts(("face", "teeth"), np.array([0, 0, 1]))
    >>> parts.triangles("teeth").tolist()
    [2]
    """

    names: tuple[str, ...]
    of_triangle: np.ndarray
    kind: str = "material"

    def __post_init__(self) -> None:
        of = np.asarray(self.of_triangle, np.int64)
        if of.ndim != 1 or (len(of) and (of.min() < 0 or of.max() >= len(self.names))):
            raise ValueError("every triangle's part must index the part names")
        object.__setattr__(self, "of_triangle", of)

    def triangles(self, name: str) -> np.ndarray:
        """The triangles of the part ``name``, (k,) int64 (empty for an unknown name)."""
        if name not in self.names:
            return np.zeros(0, np.int64)
        return np.flatnonzero(self.of_triangle == self.names.index(name))


@dataclasses.dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh, with where it came from and, read from OBJ, the file's layout.

    Attributes
    ----------
    V : (n, 3) float64 array
        Vertex positions, in file order (marker indices refer to this order).
    F : (m, 3) int64 array
        Triangles (polygons fan-triangulated), 0-based vertex indices.
    path : Path or None
        Where it was read from.
    faces_digest : str
        Hash of the face records as written; equal digests mean equal connectivity.
    sha256 : str
        Hash of the whole file.
    layout : ObjLayout or None
        The OBJ file's polygons, normals and lines; None for a mesh from arrays
        (written as plain ``v`` and ``f`` lines).
    parts : Parts or None
        The file's named parts (one name per triangle); None where the file names
        none (the mesh is then one part per connected piece).

    Examples
    --------
    >>> mesh = Mesh(np.eye(3), np.array([[0, 1, 2]]))
    >>> mesh.polygon_sizes.tolist(), mesh.n_normals, mesh.layout is None
    ([3], 0, True)
    """

    V: np.ndarray
    F: np.ndarray
    _: dataclasses.KW_ONLY
    path: Path | None = None
    faces_digest: str = ""
    sha256: str = ""
    layout: ObjLayout | None = dataclasses.field(repr=False, default=None)
    parts: Parts | None = dataclasses.field(repr=False, default=None)

    def __post_init__(self) -> None:
        if self.parts is not None and len(self.parts.of_triangle) != len(self.F):
            raise ValueError(f"the mesh's parts name {len(self.parts.of_triangle)} triangles, "
                             f"it has {len(self.F)}")

    @property
    def polygon_sizes(self) -> np.ndarray:
        """Corner count of every polygon, (p,): the file's, else 3 for every triangle."""
        if self.layout is None:
            return np.full(len(self.F), 3, np.int64)
        return self.layout.polygon_sizes

    @property
    def polygon_of_triangle(self) -> np.ndarray:
        """The polygon every triangle was fanned from, (m,): the file's, else itself."""
        if self.layout is None:
            return np.arange(len(self.F), dtype=np.int64)
        return self.layout.polygon_of_triangle

    @property
    def corner_vn(self) -> np.ndarray:
        """Normal record of every polygon corner, (c,): the file's, else -1 (none)."""
        if self.layout is None:
            return np.full(3 * len(self.F), -1, np.int64)
        return self.layout.corner_vn

    @property
    def n_normals(self) -> int:
        """Number of normal (``vn``) records of the file, 0 without one."""
        return 0 if self.layout is None else len(self.layout.vn_lines)

    @property
    def has_polygons(self) -> bool:
        """True if any face has more than three corners."""
        sizes = self.polygon_sizes
        return bool(len(sizes) and sizes.max() > 3)


def mesh_from_arrays(V: np.ndarray, F: np.ndarray) -> Mesh:
    """A :class:`Mesh` of arrays that came from no file (written as plain v/f lines).

    Examples
    --------
    >>> mesh_from_arrays([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]]).V.dtype
    dtype('float64')
    """
    return Mesh(np.asarray(V, np.float64), np.asarray(F, np.int64))


@dataclasses.dataclass(frozen=True, eq=False)
class PoseHeader:
    """What a writer knows of poses before it gets their positions (a stream of them).

    Attributes
    ----------
    mesh : Mesh
        The mesh posed (its connectivity, and the layout of the file it came from).
    names : tuple of str
        One name per pose (output files and morph targets are named after them).
    comments : tuple of str
        One comment per pose (written where a format has room for it), or empty.
    name : str
        File name (without suffix) of formats that write all poses into one file.
    fps : float or None
        Frame rate of a sequence (an animation, one pose per frame); None when the
        poses are independent shapes (blendshapes), which formats keep unanimated.

    Raises
    ------
    ValueError
        Comments that are not one per pose.
    ConfigError
        A frame rate that is not a positive number.
    """

    mesh: Mesh
    names: tuple[str, ...]
    comments: tuple[str, ...] = ()
    name: str = "poses"
    fps: float | None = DEFAULT_FPS

    def __post_init__(self) -> None:
        if self.comments and len(self.comments) != len(self.names):
            raise ValueError("one name (and comment) per pose is needed")
        if self.fps is not None and not 0 < self.fps < float("inf"):
            raise ConfigError(f"the frame rate must be a positive number, not {quoted(self.fps)}",
                              parameter="fps")


@dataclasses.dataclass(frozen=True, eq=False)
class PoseSet:
    """Poses of one mesh, as every writer gets them: a :class:`PoseHeader` (see it for
    the attributes other than ``V_poses``) with the positions.

    Attributes
    ----------
    V_poses : (P, n, 3) float array
        Vertex positions of every pose, in the mesh's vertex order.

    Raises
    ------
    ValueError
        ``V_poses`` does not fit the mesh, or names (comments) are not one per pose.
    ConfigError
        A frame rate that is not a positive number.
    """

    mesh: Mesh
    V_poses: np.ndarray
    names: tuple[str, ...]
    comments: tuple[str, ...] = ()
    name: str = "poses"
    fps: float | None = DEFAULT_FPS

    def __post_init__(self) -> None:
        if self.V_poses.ndim != 3 or self.V_poses.shape[1:] != self.mesh.V.shape:
            raise ValueError(f"V_poses has shape {self.V_poses.shape}, expected (P, "
                             f"{len(self.mesh.V)}, 3) for the mesh")
        if len(self.V_poses) != len(self.names):
            raise ValueError("one name (and comment) per pose is needed")
        self.header  # noqa: B018 - checks the comments and the frame rate

    @property
    def header(self) -> PoseHeader:
        """The poses without their positions."""
        return PoseHeader(mesh=self.mesh, names=tuple(self.names), comments=tuple(self.comments),
                          name=self.name, fps=self.fps)

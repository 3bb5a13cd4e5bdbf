"""The mesh every format reads into and writes from, and the poses every writer gets.

:class:`Mesh` is plain arrays, ``V (n, 3)`` and ``F (m, 3)``, with where it came
from, and what formats share: the file's polygons and normal records
(:class:`Polygons`), its named parts and materials (:class:`Parts`), UVs and
material colours (:class:`Surface`). What only the reading format needs to write
results in its own file (OBJ: its lines) is its ``extra``, opaque to the rest; a mesh
made from arrays has none of these and is one triangle per polygon without normals.

Nothing here reads or writes files: that is :mod:`deftransfer.io`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from .errors import ConfigError, quoted
from .settings import DEFAULT_FPS


@dataclasses.dataclass(frozen=True, eq=False)
class Polygons:
    """The faces as the file wrote them, where they are not all triangles or carry
    normal records (OBJ, FBX and USD write polygons): results are written in them.

    Attributes
    ----------
    sizes : (p,) int64 array
        Corner count of every polygon, in file order.
    of_triangle : (m,) int64 array
        For each triangle of the mesh, the polygon it was fanned from.
    corner_normal : (c,) int64 array
        Normal record of every polygon corner (0-based, -1 where none is given),
        ``c = sizes.sum()``.
    n_normals : int
        Number of normal records (corners sharing one are smoothed together).
    """

    sizes: np.ndarray
    of_triangle: np.ndarray
    corner_normal: np.ndarray
    n_normals: int = 0


@dataclasses.dataclass(frozen=True, eq=False)
class Surface:
    """What a renderer needs of a mesh besides positions: UVs and materials, per
    polygon corner and polygon (:attr:`Mesh.polygons`; one triangle each without).

    Attributes
    ----------
    uv : (t, 2) float64 array
        Texture coordinates (u, v; v up).
    corner_uv : (c,) int64 array
        UV of every polygon corner (-1 where none is given).
    polygon_material : (p,) int64 array
        Index into ``material_names`` of every polygon (-1 for none).
    material_names : tuple of str
        The materials, in order of first use.
    material_colors : tuple of tuple of float
        Base colour (r, g, b, a) of every material (a default grey where unknown).
    """

    uv: np.ndarray
    corner_uv: np.ndarray
    polygon_material: np.ndarray
    material_names: tuple[str, ...] = ()
    material_colors: tuple[tuple[float, float, float, float], ...] = ()


#: Base colour of a material whose file gives none.
DEFAULT_COLOR = (0.8, 0.8, 0.8, 1.0)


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
    """A triangle mesh, with where it came from, its polygons and named parts.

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
    polygons : Polygons or None
        The file's polygons and normal records; None for one triangle per polygon
        without normals (a mesh from arrays, or from a format without polygons).
    parts : Parts or None
        The file's named parts (one name per triangle); None where the file names
        none (the mesh is then one part per connected piece).
    materials : Parts or None
        Every triangle's material (``kind`` "material"), where the file names any.
    extra : object or None
        What the format that read the mesh keeps for writing results in its own file
        (OBJ: its lines), opaque to every other module. An ``extra`` with a
        ``surface(mesh)`` method gives :attr:`surface`.

    Examples
    --------
    >>> mesh = Mesh(np.eye(3), np.array([[0, 1, 2]]))
    >>> mesh.polygon_sizes.tolist(), mesh.n_normals, mesh.polygons is None
    ([3], 0, True)
    """

    V: np.ndarray
    F: np.ndarray
    _: dataclasses.KW_ONLY
    path: Path | None = None
    faces_digest: str = ""
    sha256: str = ""
    polygons: Polygons | None = dataclasses.field(repr=False, default=None)
    parts: Parts | None = dataclasses.field(repr=False, default=None)
    materials: Parts | None = dataclasses.field(repr=False, default=None)
    extra: object | None = dataclasses.field(repr=False, default=None)

    def __post_init__(self) -> None:
        for named in (self.parts, self.materials):
            if named is not None and len(named.of_triangle) != len(self.F):
                raise ValueError(f"the mesh's parts name {len(named.of_triangle)} triangles, "
                                 f"it has {len(self.F)}")

    @property
    def polygon_sizes(self) -> np.ndarray:
        """Corner count of every polygon, (p,): the file's, else 3 for every triangle."""
        if self.polygons is None:
            return np.full(len(self.F), 3, np.int64)
        return self.polygons.sizes

    @property
    def polygon_of_triangle(self) -> np.ndarray:
        """The polygon every triangle was fanned from, (m,): the file's, else itself."""
        if self.polygons is None:
            return np.arange(len(self.F), dtype=np.int64)
        return self.polygons.of_triangle

    @property
    def corner_vn(self) -> np.ndarray:
        """Normal record of every polygon corner, (c,): the file's, else -1 (none)."""
        if self.polygons is None:
            return np.full(3 * len(self.F), -1, np.int64)
        return self.polygons.corner_normal

    @property
    def n_normals(self) -> int:
        """Number of normal records of the file, 0 without one."""
        return 0 if self.polygons is None else self.polygons.n_normals

    @property
    def has_polygons(self) -> bool:
        """True if any face has more than three corners."""
        sizes = self.polygon_sizes
        return bool(len(sizes) and sizes.max() > 3)

    @property
    def surface(self) -> Surface:
        """UVs and materials: the reading format's (``extra.surface``), else the
        materials named per triangle (:attr:`materials`), without UVs."""
        read = getattr(self.extra, "surface", None)
        if read is not None:
            return read(self)
        n = int(self.polygon_sizes.sum())
        if self.materials is None:
            return Surface(np.zeros((0, 2)), np.full(n, -1, np.int64),
                           np.full(len(self.polygon_sizes), -1, np.int64))
        names = self.materials.names
        of_polygon = np.full(len(self.polygon_sizes), -1, np.int64)
        of_polygon[self.polygon_of_triangle] = self.materials.of_triangle
        return Surface(np.zeros((0, 2)), np.full(n, -1, np.int64), of_polygon, names,
                       (DEFAULT_COLOR,) * len(names))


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

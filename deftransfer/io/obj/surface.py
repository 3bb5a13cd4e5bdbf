"""What an OBJ mesh keeps for itself (:class:`ObjExtra`: the file's lines), and the
UVs and materials read from them on demand (:func:`obj_surface`)."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np

from ...errors import DeftransferWarning, MeshError
from ...mesh import DEFAULT_COLOR, Mesh, Surface
from ..mtl import read_mtl
from .records import corner_indices, keyword_lines, resolve


@dataclasses.dataclass(frozen=True, eq=False)
class ObjExtra:
    """An OBJ mesh's :attr:`~deftransfer.mesh.Mesh.extra`: the file's lines, the
    template its results are written into (the ``v`` and ``vn`` lines replaced,
    everything else kept: faces as written, ``vt``, materials, groups, comments, line
    endings).

    Attributes
    ----------
    lines : (k,) object array of bytes
        Every line of the file, without its ``\\n`` (a ``\\r`` is kept).
    v_lines : (n,) int64 array
        Index in ``lines`` of every ``v`` record, in file order.
    vn_lines : (n_normals,) int64 array
        Index in ``lines`` of every ``vn`` record, in file order.
    crlf : bool
        True if the file's lines end in ``\\r\\n``.
    """

    lines: np.ndarray
    v_lines: np.ndarray
    vn_lines: np.ndarray
    crlf: bool = False

    def surface(self, mesh: Mesh) -> Surface:
        """The mesh's UVs and materials (base colours from its ``mtllib`` files; a
        missing file warns and gives its materials a default colour)."""
        found = obj_surface(mesh)
        colors: dict[str, tuple] = {}
        for lib in found.material_libraries:
            if not lib.is_file():
                warnings.warn(f"{lib}: material library not found; the materials get a "
                              "default colour", DeftransferWarning, stacklevel=3)
                continue
            colors.update({k: tuple(float(x) for x in v) for k, v in read_mtl(lib).items()})
        return Surface(found.uv, found.corner_vt, found.polygon_material, found.material_names,
                       tuple(colors.get(n, DEFAULT_COLOR) for n in found.material_names))


@dataclasses.dataclass(frozen=True, eq=False)
class ObjSurface:
    """What a renderer needs from an OBJ file besides positions: UVs and materials.

    Attributes
    ----------
    uv : (t, 2) float64 array
        The ``vt`` records (u, v), in file order.
    corner_vt : (c,) int64 array
        UV index of every polygon corner (0-based, -1 where none is given).
    polygon_material : (p,) int64 array
        Index into ``material_names`` of every polygon's ``usemtl`` (-1 for none).
    material_names : tuple of str
        The materials used, in order of first use.
    material_libraries : tuple of Path
        The ``mtllib`` files named, resolved relative to the OBJ file.
    """

    uv: np.ndarray
    corner_vt: np.ndarray
    polygon_material: np.ndarray
    material_names: tuple[str, ...]
    material_libraries: tuple[Path, ...]


def _uv_floats(records: list[bytes], path: Path, lines: np.ndarray) -> np.ndarray:
    """The first two numbers of every ``vt`` record -> (t, 2) array."""
    tokens = b" ".join(records).split()
    for width in (3, 4):
        if len(tokens) == width * len(records):
            try:
                X = np.array(tokens, dtype=object).reshape(-1, width)[:, 1:3].astype(np.float64)
            except ValueError:
                break
            if np.isfinite(X).all():
                return X
    for i, r in enumerate(records):
        try:
            np.array(r.split()[1:3], dtype=np.float64).reshape(2)
        except ValueError:
            raise MeshError(f"{path}: line {lines[i] + 1}: a texture coordinate needs two "
                            f"numbers, found {r.decode(errors='replace').strip()!r}") from None
    return np.array([r.split()[1:3] for r in records], dtype=np.float64)


def _libraries(line: bytes, folder: Path) -> list[Path]:
    """The material libraries an ``mtllib`` line names: the whole rest of the line when a
    file has that name (``mtllib my materials.mtl``), else every word (the standard's
    list of names)."""
    rest = line.split(b"#", 1)[0].split(maxsplit=1)
    if len(rest) < 2:
        return []
    whole = folder / rest[1].strip().decode(errors="replace")
    if whole.is_file():
        return [whole]
    return [folder / n.decode(errors="replace") for n in rest[1].split()]


def obj_surface(mesh: Mesh) -> ObjSurface:
    """The UVs and materials of the OBJ file ``mesh`` was read from (none without a file).

    Raises
    ------
    MeshError
        A malformed ``vt`` record or UV index.
    """
    layout = mesh.extra
    n_corners = int(mesh.polygon_sizes.sum())
    if not isinstance(layout, ObjExtra):
        return ObjSurface(np.zeros((0, 2)), np.full(n_corners, -1), np.full(
            len(mesh.polygon_sizes), -1), (), ())
    path = mesh.path or Path("mesh.obj")
    data = b"\n".join(layout.lines.tolist())
    f_lines = np.flatnonzero(keyword_lines(data, b"f"))
    is_vt = keyword_lines(data, b"vt")
    vt_lines = np.flatnonzero(is_vt)
    uv = _uv_floats(layout.lines[vt_lines].tolist(), path, vt_lines)
    corner_vt = np.full(n_corners, -1, np.int64)
    if len(uv):  # the faces are parsed again only for their UV indices
        sizes, _, _, raw_vt = corner_indices(layout.lines[f_lines].tolist(), path, f_lines)
        has_vt = raw_vt != 0
        corner_line = np.repeat(f_lines, sizes)[has_vt]
        corner_vt[has_vt] = resolve(raw_vt[has_vt], np.cumsum(is_vt)[corner_line], len(uv),
                                     path, "texture coordinate", corner_line)
    use_lines = np.flatnonzero(keyword_lines(data, b"usemtl"))
    used = [ln.split(maxsplit=1)[1].strip().decode(errors="replace")
            if len(ln.split()) > 1 else "" for ln in layout.lines[use_lines].tolist()]
    names = tuple(dict.fromkeys(n for n in used if n))
    number = {n: i for i, n in enumerate(names)}
    of_use = np.array([number.get(n, -1) for n in used] + [-1], np.int64)
    polygon_material = of_use[np.searchsorted(use_lines, f_lines) - 1]
    libraries = []
    for ln in layout.lines[np.flatnonzero(keyword_lines(data, b"mtllib"))].tolist():
        libraries += _libraries(ln, path.parent)
    return ObjSurface(uv, corner_vt, polygon_material, names, tuple(dict.fromkeys(libraries)))

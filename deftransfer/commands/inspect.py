"""``deftransfer inspect``: what deftransfer will read of a mesh file, in a paragraph.

The mesh as read (vertices, triangles, connected pieces), its named parts with their
counts, its materials, then what its format says besides (morph targets, animations,
skins, axis and units, extensions: :func:`deftransfer.io.mesh_facts`) and every warning
the read gave.
"""

from __future__ import annotations

import os
import textwrap
import warnings
from pathlib import Path

import numpy as np

from ..errors import DeftransferWarning, MeshError, printable, quoted
from ..geometry import vertex_components
from ..io import FORMATS, mesh_facts, read_mesh

#: Parts listed by name before the rest are counted.
LISTED_PARTS = 12


def _parts(mesh) -> str:
    parts = mesh.parts
    listed = []
    for k, name in enumerate(parts.names[:LISTED_PARTS]):
        rows = parts.of_triangle == k
        listed.append(f"{quoted(name or '(unnamed)')} {len(np.unique(mesh.F[rows]))} vertices, "
                      f"{int(rows.sum())} triangles")
    more = len(parts.names) - LISTED_PARTS
    return (f"{len(parts.names)} parts by {parts.kind}: " + ", ".join(listed)
            + (f" and {more} more" if more > 0 else ""))


def describe(path: str | os.PathLike, object: str | None = None, width: int = 100) -> str:
    """A paragraph on what deftransfer reads of the mesh file ``path`` (with
    ``object``, of its mesh or node of that name).

    Raises
    ------
    MeshError
        The file is refused (the message says why and how to fix it), or holds poses,
        not a mesh.
    """
    suffix = Path(path).suffix.lower()
    poses = [f.name for f in FORMATS.values() if f.suffix == suffix and f.read_mesh is None
             and f.read is not None]
    if poses:
        raise MeshError(f"{printable(path)}: a pose file ({poses[0]}), not a mesh: its frames "
                        "are poses of a source reference (--poses, or source: poses: in a "
                        "config)")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DeftransferWarning)
        mesh = read_mesh(path, object)
        facts = mesh_facts(path, object)
    pieces, _ = vertex_components(len(mesh.V), mesh.F)
    said = [f"{len(mesh.V)} vertices, {len(mesh.F)} triangles in {pieces} connected "
            f"piece{'s' if pieces != 1 else ''}"]
    said.append(_parts(mesh) if mesh.parts is not None else "no named parts")
    if mesh.materials is not None:
        said.append("materials " + ", ".join(quoted(n or "(none)") for n in mesh.materials.names))
    said += facts
    said += [f"warning: {w.message}" for w in caught if issubclass(w.category, DeftransferWarning)]
    text = f"{printable(path)}: " + "; ".join(said) + "."
    return textwrap.fill(text, width=width, break_on_hyphens=False, break_long_words=False)

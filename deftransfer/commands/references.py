"""The reference meshes the commands read: one mesh of a glTF scene picked by name
(``--object``), and the note on the parts a scene was read as."""

from __future__ import annotations

import os

from ..errors import ConfigError, printable, quoted
from ..io import Mesh, mesh_objects, read_mesh


def parts_read(**meshes: Mesh) -> list[str]:
    """One note per mesh read from a scene of several meshes: its parts' names."""
    notes = []
    for role, mesh in meshes.items():
        if mesh.parts is not None and mesh.parts.kind == "mesh":
            names = mesh.parts.names
            shown = ", ".join(quoted(n or "(unnamed)") for n in names[:8])
            more = f" and {len(names) - 8} more" if len(names) > 8 else ""
            notes.append(f"{role} {printable(mesh.path.name if mesh.path else 'mesh')}: "
                         f"{len(names)} parts by {mesh.parts.kind}: {shown}{more}")
    return notes


def picked_references(source_path: str | os.PathLike, target_path: str | os.PathLike,
                      object: str | None) -> tuple[str | os.PathLike | Mesh, ...]:
    """The source and target references as given, or with ``object`` (``--object``),
    the mesh (or node) of that name read from each reference that has one.

    Raises
    ------
    ConfigError
        Neither reference has a mesh or node so named.
    MeshError
        A reference cannot be read.
    """
    if object is None:
        return source_path, target_path
    has = [object in mesh_objects(p) for p in (source_path, target_path)]
    if not any(has):
        raise ConfigError(f"--object {quoted(object)}: neither {printable(source_path)} nor "
                          f"{printable(target_path)} has a mesh or node of that name; "
                          "deftransfer inspect lists their parts", parameter="object")
    return tuple(read_mesh(p, object) if h else p
                 for p, h in zip((source_path, target_path), has, strict=True))

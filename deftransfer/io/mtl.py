"""Wavefront material libraries (``.mtl``): the base colour of every material, and the
files a library names (its textures), to copy it beside results."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from ..errors import MeshError, quoted
from ..mesh import DEFAULT_COLOR
from .input_files import read_bytes


def read_mtl(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Material name -> base colour, an RGBA (4,) float array, from ``Kd`` and ``d``/``Tr``.

    Raises
    ------
    MeshError
        The file is missing or unreadable, or a colour is not three numbers in [0, 1].
    """
    path = Path(path)
    text = read_bytes(path, MeshError, "material").decode("utf-8", errors="replace")
    colors: dict[str, np.ndarray] = {}
    current = None
    for number, line in enumerate(text.splitlines(), 1):
        parts = line.split("#", 1)[0].split()
        if not parts:
            continue
        key, values = parts[0].lower(), parts[1:]
        if key == "newmtl":
            current = " ".join(values)
            colors[current] = np.array(DEFAULT_COLOR)
            continue
        if current is None or key not in ("kd", "d", "tr"):
            continue
        want = 3 if key == "kd" else 1
        try:
            x = np.array(values[:want], dtype=np.float64)
        except ValueError:
            x = np.zeros(0)
        if len(x) != want or not np.isfinite(x).all():
            raise MeshError(f"{path}: line {number}: {parts[0]} needs {want} number"
                            f"{'s' if want > 1 else ''}, found {quoted(line.strip())}")
        x = np.clip(x, 0.0, 1.0)
        if key == "kd":
            colors[current][:3] = x
        else:
            colors[current][3] = x[0] if key == "d" else 1.0 - x[0]
    return colors


#: Options of a texture statement (``map_Kd -s 1 1 1 skin.png``) and the most values each
#: takes (``-o``, ``-s`` and ``-t`` take one to three numbers).
_MAP_OPTIONS = {"-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1,
                "-imfchan": 1, "-mm": 2, "-o": 3, "-s": 3, "-t": 3, "-texres": 1, "-type": 1}

#: The first bytes of a material library that deftransfer copied (its provenance line).
COPY_HEADER = b"# deftransfer: copied from "


def _is_number(word: str) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True


def texture_names(data: bytes) -> list[tuple[int, str]]:
    """The files a material library's texture statements name (``map_*``, ``bump``,
    ``disp``, ``decal``, ``refl``, ``norm``): (line index, file name as written), options
    skipped (the name is the rest of the line, spaces and all).

    >>> texture_names(b"newmtl a\\nKd 1 1 1\\nmap_Kd -s 2 2 skin tone.png\\nbump n.png\\n")
    [(2, 'skin tone.png'), (3, 'n.png')]
    """
    out = []
    for number, raw in enumerate(data.split(b"\n")):
        words = raw.decode("utf-8", errors="surrogateescape").split("#", 1)[0].split()
        if not words or not (words[0].lower().startswith("map_") or words[0].lower() in
                             ("bump", "disp", "decal", "refl", "norm")):
            continue
        k = 1
        while k < len(words) and words[k].lower() in _MAP_OPTIONS:
            most = _MAP_OPTIONS[words[k].lower()]
            k += 1
            taken = 0
            while taken < most and k < len(words) - 1 and (
                    _is_number(words[k]) or words[k].lower() in ("on", "off", "l", "m", "z")):
                k, taken = k + 1, taken + 1
        if k < len(words):
            out.append((number, " ".join(words[k:])))
    return out


@dataclasses.dataclass(frozen=True)
class LibraryCopy:
    """A material library copied beside results: where its copy and its textures go.

    Attributes
    ----------
    name : str
        The copy's name, relative to the results folder (for the ``mtllib`` line): the
        name as written when it stays inside the folder, else the file's name.
    data : bytes
        The copy: a provenance comment (:data:`COPY_HEADER`), then the library with the
        textures renamed where their copies are (the line otherwise as written).
    textures : tuple of (str, Path)
        Every texture file found: its copy's name relative to the results folder, and
        the file.
    """

    name: str
    data: bytes
    textures: tuple[tuple[str, Path], ...]


def _inside(name: str) -> bool:
    """True if ``name`` is a relative path that stays inside its folder."""
    parts = Path(name.replace("\\", "/")).parts
    return bool(parts) and not Path(name).is_absolute() and ".." not in parts \
        and not Path(name).drive


def library_copy(folder: Path, name: str) -> LibraryCopy | None:
    """The copy of the material library an OBJ file in ``folder`` names ``name``
    (``mtllib name``), for results in another folder; None if there is no such file.

    A library or texture named by a relative path inside its folder keeps that path in
    the copy; one named by an absolute path or one leading out (``../tex/skin.png``) is
    copied under its file name and renamed in the copy. Textures that do not exist are
    left as written.

    Raises
    ------
    MeshError
        The library cannot be read.
    """
    source = Path(name) if Path(name).is_absolute() else folder / name
    if not source.is_file():
        return None
    copy_name = Path(name).as_posix() if _inside(name) else source.name
    data = read_bytes(source, MeshError, "material")
    lines = data.split(b"\n")
    prefix = Path(copy_name).parent
    textures = []
    for number, texture in texture_names(data):
        file = Path(texture) if Path(texture).is_absolute() else source.parent / texture
        if not file.is_file():
            continue
        kept = _inside(texture)
        relative = Path(texture).as_posix() if kept else file.name
        textures.append(((prefix / relative).as_posix(), file))
        if not kept:
            line = lines[number].decode("utf-8", errors="surrogateescape")
            at = line.rindex(texture)
            lines[number] = (line[:at] + relative + line[at + len(texture):]).encode(
                "utf-8", errors="surrogateescape")
    header = COPY_HEADER + os.path.abspath(source).encode("utf-8", errors="surrogateescape")
    return LibraryCopy(copy_name, header + b"\n" + b"\n".join(lines), tuple(textures))


def copied_library(path: Path) -> bool:
    """True if ``path`` is a material library deftransfer copied (it may replace it)."""
    try:
        with open(path, "rb") as fh:
            return fh.read(len(COPY_HEADER)) == COPY_HEADER
    except OSError:
        return False

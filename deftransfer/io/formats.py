"""The registry of result and pose file formats, by name.

A format is one module of this package that ends with ``register(Format(...))``:
a writer turns the transferred poses (:class:`PoseSet`) into files, a reader
turns a pose file into named poses of a reference mesh. The pipeline and the
CLI only look formats up here, so adding one is adding its module (and its
import in ``io/__init__.py``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

from ..errors import ConfigError, quoted
from ..mesh import Mesh, PoseSet

#: ``writer(poses)`` yields ``(file name, bytes)`` for every file of a result.
Writer = Callable[[PoseSet], Iterator[tuple[str, bytes]]]
#: ``reader(path, reference)`` returns the pose names and a (P, n, 3) array.
Reader = Callable[[Path, Mesh], tuple[list[str], np.ndarray]]


@dataclasses.dataclass(frozen=True)
class Format:
    """A file format: its name, file suffix, and a writer and/or a reader."""

    name: str
    suffix: str
    description: str
    write: Writer | None = None
    read: Reader | None = None


_FORMATS: dict[str, Format] = {}

#: Format of results and pose files when none is named.
DEFAULT_FORMAT = "obj"


def register(fmt: Format) -> Format:
    """Add ``fmt`` to the registry (a later registration of a name replaces it)."""
    _FORMATS[fmt.name] = fmt
    return fmt


def output_format(name: str) -> Format:
    """The format called ``name`` that can write results.

    Raises
    ------
    ConfigError
        No format of that name writes results.
    """
    fmt = _FORMATS.get(name.strip().lower())
    if fmt is None or fmt.write is None:
        known = ", ".join(sorted((n for n, f in _FORMATS.items() if f.write is not None),
                                 key=lambda n: (n != DEFAULT_FORMAT, n)))
        raise ConfigError(f"unknown output format {quoted(name)}; choose from {known}",
                          parameter="formats")
    return fmt


def pose_format(path: str | Path) -> Format:
    """The format that reads the pose file ``path``, by its suffix (OBJ for any other)."""
    suffix = Path(path).suffix.lower()
    for fmt in _FORMATS.values():
        if fmt.read is not None and fmt.suffix == suffix:
            return fmt
    return _FORMATS[DEFAULT_FORMAT]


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

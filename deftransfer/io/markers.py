"""Marker files and marker lists -> (k, 2) int64 arrays of (source, target) vertex indices.

Formats: YAML (a ``markers:`` key or a bare list or mapping), ``.txt`` (``source
target`` per line) and ``.cons`` (a count line, then ``source, target`` lines).
Indices are 0-based.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import MarkerError, quoted
from ..validate import unique_markers
from .input_files import read_bytes, yaml_value

_MAX_INDEX = np.iinfo(np.int64).max


#: What read_markers accepts, for messages about files it cannot read.
FORMATS = (
    "YAML (.yml/.yaml: a 'markers:' list of \"source:target\" strings, [source, target] pairs "
    "or {source: target} mappings), .txt ('source target' per line) or .cons (a count line, "
    "then 'source, target' per line); indices 0-based, source first"
)
_YAML_SUFFIXES = (".yml", ".yaml")

#: A single "source:target" marker written as a bare string (not a file name).
_ONE_MARKER = r"\s*\d+\s*[:,]\s*\d+\s*"


def names_marker_file(value: Any) -> bool:
    """True if a ``markers:`` value is the name of a marker file, not a marker list."""
    return isinstance(value, str) and not re.fullmatch(_ONE_MARKER, value)


def vertex_index(value: Any, where: str) -> int:
    """A 0-based vertex index written as ``value`` (a whole number, or text of one).

    Raises
    ------
    MarkerError
        Not a whole number, negative, or too large for any mesh; named by ``where``.
    """
    if isinstance(value, bool):
        raise MarkerError(f"{where}: {quoted(value)} is not a vertex index")
    if isinstance(value, (int, np.integer)):
        out = int(value)
    elif isinstance(value, float) and value.is_integer():
        out = int(value)
    elif isinstance(value, str) and re.fullmatch(r"\s*[+-]?[0-9]{1,30}\s*", value):
        out = int(value)
    else:
        raise MarkerError(
            f"{where}: {quoted(value)} is not a vertex index (expected a whole number, 0-based)"
        )
    if out < 0:
        raise MarkerError(f"{where}: vertex index {out} is negative (indices are 0-based)")
    if out > _MAX_INDEX:  # would overflow int64 arrays; no mesh has that many vertices
        raise MarkerError(
            f"{where}: vertex index {out} is out of range (far more than any mesh's vertex "
            "count; indices are 0-based)"
        )
    return out


def _marker_entry(entry: Any, where: str) -> tuple[int, int]:
    if isinstance(entry, str):
        parts = re.split(r"\s*[:,\s]\s*", entry.strip())
        if len(parts) != 2 or not all(parts):
            raise MarkerError(
                f"{where}: {quoted(entry)} is not a marker (expected \"source:target\", "
                "e.g. \"12:40\")"
            )
        return vertex_index(parts[0], where), vertex_index(parts[1], where)
    if isinstance(entry, Mapping):
        if len(entry) != 1:
            raise MarkerError(
                f"{where}: {quoted(dict(entry))} is not a marker (expected one "
                "{source: target} pair)"
            )
        ((s, t),) = entry.items()
        return vertex_index(s, where), vertex_index(t, where)
    if isinstance(entry, Sequence) and not isinstance(entry, (bytes, bytearray)):
        if len(entry) != 2:
            raise MarkerError(f"{where}: {quoted(list(entry))} is not a [source, target] pair")
        return vertex_index(entry[0], where), vertex_index(entry[1], where)
    raise MarkerError(
        f"{where}: {quoted(entry)} is not a marker (use \"source:target\", [source, target] "
        "or {source: target})"
    )


def parse_markers(obj: Any, where: str) -> np.ndarray:
    """Markers from a parsed YAML value -> (k, 2) int64 array of (source, target) indices.

    Accepts a list of ``"s:t"`` strings, ``[s, t]`` pairs or ``{s: t}`` mappings, or
    one mapping ``{s: t, ...}``. Exact repeats are dropped.

    Raises
    ------
    MarkerError
        Malformed entries, negative or non-integer indices, one source vertex given
        two targets, or no markers at all.
    """
    if isinstance(obj, Mapping):
        items = [_marker_entry({k: v}, f"{where}[{quoted(k)}]") for k, v in obj.items()]
    elif isinstance(obj, Sequence) and not isinstance(obj, (str, bytes)):
        items = [_marker_entry(e, f"{where}[{i}]") for i, e in enumerate(obj)]
    elif obj is None:
        items = []
    else:
        raise MarkerError(f"{where}: expected a list of markers, found {type(obj).__name__}")
    return _checked_markers(items, where)


def _checked_markers(items: list[tuple[int, int]], where: str) -> np.ndarray:
    if not items:
        raise MarkerError(f"{where}: no markers; give at least one source:target vertex pair")
    return unique_markers(np.array(items, np.int64), where)


def read_markers(path: str | os.PathLike) -> np.ndarray:
    """Read a marker file -> (k, 2) int64 array of 0-based (source, target) vertex indices.

    Formats: YAML (``.yml``/``.yaml``, a ``markers:`` key or a bare list/mapping),
    ``.txt`` (``source target  # comment`` per line) and ``.cons`` (first line a
    count, then ``source, target`` per line).

    Raises
    ------
    MarkerError
    """
    path = Path(path)
    data = read_bytes(path, MarkerError, "marker")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise MarkerError(f"{path}: not a text file") from err
    suffix = path.suffix.lower()
    if suffix == ".txt":
        return _markers_txt(text, path)
    if suffix == ".cons":
        return _markers_cons(text, path)
    try:
        obj = yaml_value(text, path, MarkerError)
    except MarkerError as err:
        if suffix in _YAML_SUFFIXES:
            raise
        raise MarkerError(f"{path}: not a marker file deftransfer reads; the formats are "
                          f"{FORMATS}") from err
    if isinstance(obj, (str, bytes, int, float, bool)):
        raise MarkerError(f"{path}: not a marker list (the file is one {type(obj).__name__} "
                          f"value); the formats are {FORMATS}")
    if isinstance(obj, Mapping) and "markers" in obj:
        value = obj["markers"]
        if names_marker_file(value):
            # A config whose markers live in another file, relative to it.
            inner = path.parent / value
            if inner.resolve() == path.resolve():
                raise MarkerError(f"{path}: markers: refers to itself")
            return read_markers(inner)
        return parse_markers(value, f"{path}: markers")
    if isinstance(obj, Mapping) and ("source" in obj or "target" in obj):
        raise MarkerError(f"{path}: has no 'markers:' list")
    return parse_markers(obj, str(path))


def _markers_txt(text: str, path: Path) -> np.ndarray:
    items = []
    for i, line in enumerate(text.splitlines()):
        body = line.split("#", 1)[0].strip()
        if not body:
            continue
        parts = re.split(r"[\s,:]+", body)
        if len(parts) != 2:
            raise MarkerError(
                f"{path}: line {i + 1}: expected 'source target', found {quoted(line.strip())}"
            )
        where = f"{path}: line {i + 1}"
        items.append((vertex_index(parts[0], where), vertex_index(parts[1], where)))
    return _checked_markers(items, str(path))


def _markers_cons(text: str, path: Path) -> np.ndarray:
    lines = [ln.strip() for ln in text.splitlines()]
    numbered = [(i, ln) for i, ln in enumerate(lines) if ln and not ln.startswith("#")]
    if not numbered:
        raise MarkerError(f"{path}: empty; expected a count line, then 'source, target' lines")
    i0, first = numbered[0]
    count = vertex_index(first, f"{path}: line {i0 + 1} (the marker count)")
    items = []
    for i, ln in numbered[1:]:
        parts = [p for p in re.split(r"[\s,]+", ln) if p]
        if len(parts) != 2:
            raise MarkerError(
                f"{path}: line {i + 1}: expected 'source, target', found {quoted(ln)}")
        where = f"{path}: line {i + 1}"
        items.append((vertex_index(parts[0], where), vertex_index(parts[1], where)))
    if len(items) != count:
        raise MarkerError(
            f"{path}: the first line says {count} markers but {len(items)} follow; fix the count"
        )
    return _checked_markers(items, str(path))


def markers_yaml(markers: np.ndarray, header: str = "") -> str:
    """The YAML marker file of ``markers`` (k, 2), as the marker picker saves it: a
    ``markers:`` list of ``"source:target"`` strings, 0-based, after ``header``'s lines
    as comments. :func:`read_markers` reads it back.

    Examples
    --------
    >>> print(markers_yaml(np.array([[12, 40], [3, 7]]), "made by hand"), end="")
    # made by hand
    markers:
      - "12:40"
      - "3:7"
    """
    M = np.asarray(markers, np.int64).reshape(-1, 2)
    lines = [f"# {line}" for line in header.splitlines()]
    lines += ["markers:"] + [f'  - "{s}:{t}"' for s, t in M.tolist()]
    return "\n".join(lines) + "\n"

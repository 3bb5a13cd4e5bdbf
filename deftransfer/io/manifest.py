"""Batch manifests: one source, its clips, and the targets to retarget every clip onto.

The layout (paths relative to the manifest; ``docs/batch.md`` is the reference)::

    source: {reference: horse.obj, pose_scale: 1}
    clips:                       # a file of many poses, or {name:, poses: glob-or-list}
      - clips/gallop.pc2
      - {name: walk, poses: "walk/*.obj", fps: 24}
    targets:
      - {name: camel, reference: camel.obj, markers: horse-camel.yml}
      - {name: zebra, reference: zebra.obj, markers: horse-zebra.yml,
         constraints: {still: true}, settings: {rotation: markers}}
    settings: {...}              # correspondence settings of every target
    output: {formats: [pc2], fps: 30}

Everything is checked here, before any work starts: unknown keys, missing files,
globs that match nothing, names used twice or unusable as file names, the
settings, constraints, formats and markers.
"""

from __future__ import annotations

import dataclasses
import glob
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, quoted
from ..settings import Constraints, Settings
from .config import (
    check_keys,
    config_file_path,
    config_file_paths,
    config_markers,
    output_section,
    parse_constraints,
    pose_scale_value,
    read_yaml_mapping,
)
from .correspondence_file import CORRESPONDENCE_NAME
from .markers import names_marker_file

#: The keys a manifest may have, at the top and in its entries.
MANIFEST_KEYS = ("source", "clips", "targets", "settings", "output")
SOURCE_KEYS = ("reference", "pose_scale")
CLIP_KEYS = ("name", "poses", "pose_scale", "fps")
TARGET_KEYS = ("name", "reference", "markers", "constraints", "settings")

#: A clip or target name: a file name on every system (letters, digits, ``_``, ``-``,
#: ``.`` and spaces inside; no path separator, no leading dot, no trailing dot or space).
_NAME = re.compile(r"\w(?:[\w. -]*[\w-])?")

#: Names a clip may not have: the target folder's own files are called so.
RESERVED_CLIP_NAMES = (Path(CORRESPONDENCE_NAME).stem,)


@dataclasses.dataclass(frozen=True, eq=False)
class Clip:
    """A clip of the manifest: named poses of the source (absolute paths)."""

    name: str
    poses: tuple[Path, ...]
    pose_scale: float | str | None
    fps: float | None
    where: str  # "manifest.yaml: clips[1] (walk)", for messages


@dataclasses.dataclass(frozen=True, eq=False)
class Target:
    """A target of the manifest: its reference mesh, markers, constraints and settings."""

    name: str
    reference: Path
    markers: np.ndarray  # (k, 2) source:target vertex pairs
    markers_path: Path | None  # the marker file named (None: listed in the manifest)
    constraints: Constraints
    settings: Settings  # the manifest's settings, with the target's own over them
    where: str


@dataclasses.dataclass(frozen=True, eq=False)
class Manifest:
    """A batch: every clip onto every target."""

    path: Path
    source_reference: Path
    clips: tuple[Clip, ...]
    targets: tuple[Target, ...]
    formats: tuple[str, ...] | None
    fps: float | None
    shapes: bool


def read_manifest(path: str | os.PathLike) -> Manifest:
    """Read and check a batch manifest (see the module notes).

    Raises
    ------
    ConfigError, MarkerError
        One line naming the manifest, the entry and the fix.
    """
    path = Path(os.path.abspath(path))
    obj = read_yaml_mapping(path)
    check_keys(obj, MANIFEST_KEYS, str(path))
    source = obj.get("source")
    if not isinstance(source, Mapping) or "reference" not in source:
        raise ConfigError(f"{path}: needs a 'source:' mapping with a 'reference:' mesh, "
                          "e.g. source: {reference: horse.obj}")
    check_keys(source, SOURCE_KEYS, f"{path}: source")
    reference = _existing(config_file_path(source["reference"], "source.reference", path),
                          "source.reference", path)
    scale = pose_scale_value(source.get("pose_scale"), path)
    settings = obj.get("settings") or {}
    if not isinstance(settings, Mapping):
        raise ConfigError(f"{path}: settings: expected a mapping of setting: value")
    if isinstance(obj.get("output"), Mapping) and "html" in obj["output"]:
        raise ConfigError(f"{path}: output.html: a batch writes no pages; leave it out")
    output = output_section(obj.get("output"), path)
    clips = _entries(obj, "clips", path, "clips/gallop.pc2 or {name: walk, poses: 'walk/*.obj'}")
    targets = _entries(obj, "targets", path,
                       "{name: camel, reference: camel.obj, markers: horse-camel.yml}")
    return Manifest(
        path=path, source_reference=reference,
        clips=_unique([_clip(c, i, path, scale) for i, c in enumerate(clips)], "clips", path),
        targets=_unique([_target(t, i, path, dict(settings)) for i, t in enumerate(targets)],
                        "targets", path),
        formats=output.formats, fps=output.fps, shapes=output.shapes,
    )


def _entries(obj: Mapping, key: str, path: Path, example: str) -> Sequence:
    entries = obj.get(key)
    if not isinstance(entries, Sequence) or isinstance(entries, str) or not entries:
        raise ConfigError(f"{path}: needs a '{key}:' list, each entry like {example}")
    return entries


def _existing(file: Path, where: str, path: Path) -> Path:
    if not file.is_file():
        raise ConfigError(f"{path}: {where}: {file} is not a file; fix the path (relative to "
                          "the manifest)")
    return file


def _name(value: Any, where: str, path: Path) -> str:
    if not isinstance(value, str) or not _NAME.fullmatch(value):
        raise ConfigError(
            f"{path}: {where}: {quoted(value)} cannot name output files; use letters, digits, "
            "'_', '-', '.' and spaces (not first or last)")
    return value


def _clip(entry: Any, i: int, path: Path, scale: float | str | None) -> Clip:
    where = f"clips[{i}]"
    if isinstance(entry, str):
        if glob.has_magic(entry):
            raise ConfigError(f"{path}: {where}: {quoted(entry)} is a pattern; name the clip: "
                              f"{{name: NAME, poses: {quoted(entry)}}}")
        file = _existing(config_file_path(entry, where, path), where, path)
        name = _name(file.stem, f"{where} (the file's name)", path)
        return Clip(name=name, poses=(file,), pose_scale=scale, fps=None,
                    where=f"{path}: {where} ({name})")
    if not isinstance(entry, Mapping):
        raise ConfigError(f"{path}: {where}: expected a pose file or {{name:, poses:}}, found "
                          f"{quoted(entry)}")
    check_keys(entry, CLIP_KEYS, f"{path}: {where}")
    if "name" not in entry or "poses" not in entry:
        raise ConfigError(f"{path}: {where}: a clip mapping needs 'name:' and 'poses:' (a file, "
                          "a glob or a list of files)")
    name = _name(entry["name"], f"{where}.name", path)
    if name.lower() in RESERVED_CLIP_NAMES:
        raise ConfigError(f"{path}: {where}.name: {quoted(name)} is the name of the target "
                          "folder's correspondence file; call the clip otherwise")
    poses = config_file_paths(entry["poses"], f"{where}.poses", path)
    if not poses:
        raise ConfigError(f"{path}: {where}.poses: lists no file; give the clip's pose files")
    for k, file in enumerate(poses):
        _existing(file, f"{where}.poses[{k}]", path)
    fps = output_section({"fps": entry["fps"]}, path).fps if "fps" in entry else None
    clip_scale = (pose_scale_value(entry["pose_scale"], path, f"{where}.pose_scale")
                  if "pose_scale" in entry else scale)
    return Clip(name=name, poses=poses, pose_scale=clip_scale, fps=fps,
                where=f"{path}: {where} ({name})")


def _target(entry: Any, i: int, path: Path, settings: dict) -> Target:
    where = f"targets[{i}]"
    if not isinstance(entry, Mapping):
        raise ConfigError(f"{path}: {where}: expected a mapping like {{name: camel, reference: "
                          f"camel.obj, markers: horse-camel.yml}}, found {quoted(entry)}")
    check_keys(entry, TARGET_KEYS, f"{path}: {where}")
    missing = [k for k in ("name", "reference", "markers") if k not in entry]
    if missing:
        raise ConfigError(f"{path}: {where}: needs '{missing[0]}:' (a target has name, "
                          "reference and markers)")
    name = _name(entry["name"], f"{where}.name", path)
    reference = _existing(config_file_path(entry["reference"], f"{where}.reference", path),
                          f"{where}.reference", path)
    if names_marker_file(entry["markers"]):
        _existing(config_file_path(entry["markers"], f"{where}.markers", path),
                  f"{where}.markers", path)
    markers, markers_path = config_markers(entry["markers"], path, f"{where}.markers")
    own = entry.get("settings") or {}
    if not isinstance(own, Mapping):
        raise ConfigError(f"{path}: {where}.settings: expected a mapping of setting: value")
    return Target(
        name=name, reference=reference, markers=markers, markers_path=markers_path,
        constraints=parse_constraints(entry.get("constraints"),
                                      f"{path}: {where}.constraints"),
        settings=Settings.from_mapping({**settings, **own}, f"{path}: {where}: settings"),
        where=f"{path}: {where} ({name})",
    )


def _unique(entries: list, key: str, path: Path) -> tuple:
    """``entries`` (clips or targets), each name once, whatever its case (the outputs of
    two would land in one file on Windows and macOS)."""
    seen: dict[str, int] = {}
    for i, entry in enumerate(entries):
        first = seen.setdefault(entry.name.lower(), i)
        if first != i:
            raise ConfigError(
                f"{path}: {key}[{i}]: the name {quoted(entry.name)} is already used by "
                f"{key}[{first}]; give each {key[:-1]} its own name")
    return tuple(entries)

"""Job configs (source, target, markers, poses, settings) and YAML settings files."""

from __future__ import annotations

import dataclasses
import glob
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, MarkerError, quoted
from ..options import from_mapping, option_names
from ..settings import Constraints, OutputOptions
from .input_files import read_bytes, yaml_value
from .markers import names_marker_file, parse_markers, read_markers, vertex_index
from .registry import output_formats


@dataclasses.dataclass(frozen=True)
class Config:
    """A job: source reference and poses, target reference, markers, settings.

    Paths are absolute (resolved relative to the config file).
    """

    path: Path
    source_reference: Path
    source_poses: tuple[Path, ...]
    target_reference: Path
    target_poses: tuple[Path, ...]
    markers: np.ndarray
    settings: Mapping[str, Any]
    pose_scale: float | str | None
    constraints: Constraints = dataclasses.field(default_factory=Constraints)
    #: ``output:``: result formats, frame rate, shapes rather than frames, pages.
    output: OutputOptions = dataclasses.field(default_factory=OutputOptions)
    #: The marker file the config names (None when the markers are listed in it).
    markers_path: Path | None = None
    #: ``source: {object}``, ``target: {object}``: the mesh (or node) of a glTF scene
    #: read as the reference, instead of the whole scene as parts.
    source_object: str | None = None
    target_object: str | None = None


#: The keys a config may have, at the top and in its sections (anything else is a typo).
CONFIG_KEYS = ("source", "target", "markers", "settings", "constraints", "output")
SECTION_KEYS = {"source": ("reference", "object", "poses", "pose_scale"),
                "target": ("reference", "object", "poses")}


def _natural_key(path: str) -> list:
    """``walk_2`` before ``walk_10``: digit runs compare as numbers."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path)]


def check_keys(obj: Mapping, known: Sequence[str], where: str) -> None:
    unknown = [k for k in obj if k not in known]
    if unknown:
        raise ConfigError(
            f"{where}: unknown key {unknown[0]!r}; the keys are {', '.join(known)}"
        )


def read_yaml_mapping(path: str | os.PathLike, error: type[Exception] = ConfigError) -> dict:
    """Read a YAML file whose top level must be a mapping."""
    path = Path(path)
    data = read_bytes(path, error, "YAML")
    obj = yaml_value(data.decode("utf-8", errors="replace"), path, error)
    if obj is None:
        obj = {}
    if not isinstance(obj, Mapping):
        raise error(f"{path}: expected a YAML mapping at the top level, found {type(obj).__name__}")
    return dict(obj)


def read_config(path: str | os.PathLike) -> Config:
    """Read a job config (the layout of ``../shared/data/*/markers-*.yml``).

    ``source: {reference, object, poses, pose_scale}``, ``target: {reference, object,
    poses}``,
    ``markers: [...]`` and an optional ``settings: {...}`` mapping. Relative paths
    are relative to the config file.

    Raises
    ------
    ConfigError, MarkerError
    """
    path = Path(os.path.abspath(path))
    obj = read_yaml_mapping(path)
    check_keys(obj, CONFIG_KEYS, str(path))
    src, tgt = _section(obj, "source", path), _section(obj, "target", path)
    if "reference" not in src or "reference" not in tgt:
        raise ConfigError(f"{path}: 'source:' and 'target:' each need a 'reference:' mesh path")
    if "markers" not in obj:
        raise ConfigError(f"{path}: needs a 'markers:' list of source:target vertex pairs")
    markers, markers_path = config_markers(obj["markers"], path)
    settings = obj.get("settings") or {}
    if not isinstance(settings, Mapping):
        raise ConfigError(f"{path}: settings: expected a mapping of setting: value")
    scale = pose_scale_value(src.get("pose_scale"), path)
    return Config(
        path=path,
        source_reference=config_file_path(src["reference"], "source.reference", path),
        source_poses=config_file_paths(src.get("poses"), "source.poses", path),
        target_reference=config_file_path(tgt["reference"], "target.reference", path),
        target_poses=config_file_paths(tgt.get("poses"), "target.poses", path),
        markers=markers,
        settings=dict(settings),
        pose_scale=scale,
        constraints=parse_constraints(obj.get("constraints"), f"{path}: constraints"),
        output=output_section(obj.get("output"), path),
        markers_path=markers_path,
        source_object=_object(src, "source", path),
        target_object=_object(tgt, "target", path),
    )


def _object(section: Mapping, name: str, path: Path) -> str | None:
    """A section's ``object:``, a mesh or node name (None when it names none)."""
    value = section.get("object")
    if value is not None and (not isinstance(value, str) or not value):
        raise ConfigError(f"{path}: {name}.object: expected the name of a mesh or node of "
                          f"the glTF scene, found {value!r}")
    return value


def _section(obj: Mapping, name: str, path: Path) -> Mapping:
    """The config's ``source:`` or ``target:`` mapping, its keys checked."""
    sec = obj.get(name)
    if not isinstance(sec, Mapping):
        raise ConfigError(f"{path}: needs a '{name}:' mapping with a 'reference:' mesh")
    check_keys(sec, SECTION_KEYS[name], f"{path}: {name}")
    return sec


def config_file_path(value: Any, where: str, path: Path) -> Path:
    """The absolute path of a file the config at ``path`` names (relative to its folder)."""
    base = path.parent
    if not isinstance(value, (str, os.PathLike)) or not str(value).strip():
        raise ConfigError(f"{path}: {where}: expected a file path, found {quoted(value)}")
    if "\0" in str(value):
        raise ConfigError(f"{path}: {where}: {quoted(value)} is not a usable path (a NUL byte)")
    try:
        # abspath, not resolve: a linked data folder keeps the names the config uses
        return Path(os.path.abspath(base / Path(value).expanduser()))
    except (RuntimeError, ValueError, OSError) as err:  # "~nobody/x", NUL bytes, loops
        raise ConfigError(
            f"{path}: {where}: {quoted(value)} is not a usable path ({err})") from err


def config_file_paths(value: Any, where: str, path: Path) -> tuple[Path, ...]:
    """The files a config's list names (one path is a list of one); a glob pattern
    (``animation/*.obj``) names its files in natural order (frame_2 before frame_10)."""
    if value is None:
        return ()
    if isinstance(value, (str, os.PathLike)):
        value = [value]
    if not isinstance(value, Sequence):
        raise ConfigError(f"{path}: {where}: expected a list of file paths")
    out: list[Path] = []
    for i, v in enumerate(value):
        p = config_file_path(v, f"{where}[{i}]", path)
        if isinstance(v, str) and glob.has_magic(v):
            out += _glob_paths(v, f"{where}[{i}]", path)
        else:
            out.append(p)
    return tuple(out)


def _glob_paths(pattern: str, where: str, path: Path) -> list[Path]:
    """The files matching a config's glob ``pattern``, in natural order."""
    base = path.parent
    full = os.path.expanduser(pattern)
    if not os.path.isabs(full):
        full = os.path.join(glob.escape(str(base)), full)
    found = sorted(glob.glob(full), key=_natural_key)
    if not found:
        raise ConfigError(f"{path}: {where}: {pattern!r} matches no file (looked in "
                          f"{base}); check the pattern")
    return [Path(os.path.abspath(f)) for f in found]


def config_markers(value: Any, path: Path, where: str = "markers"
                   ) -> tuple[np.ndarray, Path | None]:
    """The config's ``markers:`` (a marker list, or the name of a marker file), and the
    marker file's path (None for a list); ``where`` is the entry, for messages."""
    if names_marker_file(value):
        markers_path = config_file_path(value, where, path)
        return read_markers(markers_path), markers_path
    return parse_markers(value, f"{path}: {where}"), None


def pose_scale_value(scale: Any, path: Path, where: str = "source.pose_scale"
                     ) -> float | str | None:
    """``source.pose_scale`` (or the entry ``where``): a positive number, ``auto`` or None
    (not given), checked."""
    if scale is not None and scale != "auto":
        if (isinstance(scale, bool) or not isinstance(scale, (int, float))
                or not 0 < scale < float("inf")):
            raise ConfigError(
                f"{path}: {where}: expected a positive number or 'auto', "
                f"found {quoted(scale)}"
            )
        scale = float(scale)
    return scale


def parse_constraints(obj: Any, where: str = "constraints") -> Constraints:
    """Vertex constraints from a parsed YAML value (a config's ``constraints:``).

    ``follow: ["s:t", ...]`` (source vertex s, target vertex t; any marker entry
    form), ``fixed: [t, ...]``, ``still: true | false | tolerance``, ``rigid: [part, ...]``
    and ``not_rigid: [part, ...]`` (part names, :mod:`deftransfer.rigid`), ``contacts: true |
    false`` (:mod:`deftransfer.contacts`).

    Raises
    ------
    ConfigError
    """
    if obj is None:
        return Constraints()
    if not isinstance(obj, Mapping):
        raise ConfigError(f"{where}: expected a mapping with follow:, fixed: or still:")
    known = option_names(Constraints, config=True)
    unknown = sorted(set(map(str, obj)) - set(known))
    if unknown:
        raise ConfigError(
            f"{where}: unknown key {quoted(unknown[0])} (known: {', '.join(sorted(known))})")
    try:
        follow = (parse_markers(obj["follow"], f"{where}.follow") if obj.get("follow")
                  else np.zeros((0, 2), np.int64))
        fixed = obj.get("fixed") or []
        if not isinstance(fixed, Sequence) or isinstance(fixed, (str, bytes)):
            raise ConfigError(f"{where}.fixed: expected a list of target vertex indices")
        fixed = np.array([vertex_index(v, f"{where}.fixed[{i}]") for i, v in enumerate(fixed)],
                         np.int64)
    except MarkerError as err:
        raise ConfigError(str(err)) from None
    try:
        return Constraints(follow=follow, fixed=fixed, still=obj.get("still"),
                           rigid=obj.get("rigid") or (), not_rigid=obj.get("not_rigid") or (),
                           contacts=obj.get("contacts"))
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}") from None


def output_section(value: Any, path: Path) -> OutputOptions:
    """The config's ``output:`` mapping (:class:`~deftransfer.settings.OutputOptions`'
    keys), checked, its formats against the registry."""
    if value is None:
        return OutputOptions()
    if not isinstance(value, Mapping):
        raise ConfigError(f"{path}: output: expected a mapping of "
                          f"{', '.join(option_names(OutputOptions, config=True))}")
    output = from_mapping(OutputOptions, value, f"{path}: output", what="key", sep=".")
    if output.formats is not None:
        try:
            formats = tuple(f.name for f in output_formats(output.formats))
        except ConfigError as err:
            raise ConfigError(f"{path}: output.formats: {err}") from err
        output = dataclasses.replace(output, formats=formats)
    return output

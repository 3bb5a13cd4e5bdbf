"""Rename files: a YAML mapping of shape names, ``old: new`` (``--rename FILE``)."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import ConfigError, quoted
from .config import read_yaml_mapping


def read_rename(path: str | os.PathLike) -> dict[str, str]:
    """The mapping ``{old name: new name}`` of a rename file.

    Raises
    ------
    ConfigError
        Not a mapping of names to names (a missing file, bad YAML, a list, a number or
        an empty name where a name should be).
    """
    path = Path(path)
    obj = read_yaml_mapping(path)
    out: dict[str, str] = {}
    for old, new in obj.items():
        if not isinstance(old, str) or not isinstance(new, str) or not old or not new:
            raise ConfigError(f"{path}: entry {quoted(old)}: expected 'old name: new name' "
                              f"(two non-empty names), found {quoted(new)}")
        out[old] = new
    return out

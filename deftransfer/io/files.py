"""Reading a file's bytes or YAML, with errors that name the file and the fix."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def read_bytes(path: Path, error: type[Exception], what: str) -> bytes:
    """The bytes of ``path``; a missing, unreadable or odd path raises ``error``.

    ``what`` is the kind of file expected ("mesh", "marker", ...), used in the message.
    """
    try:
        return path.read_bytes()
    except FileNotFoundError as err:
        raise error(f"{path}: no such {what} file; check the path") from err
    except IsADirectoryError as err:
        raise error(f"{path}: is a folder, not a {what} file; give the path of the file") from err
    except OSError as err:
        raise error(
            f"{path}: cannot read ({err.strerror or err}); check the file's permissions"
        ) from err
    except ValueError as err:  # e.g. a NUL byte in a path that came from a config file
        raise error(f"{str(path)!r}: not a valid file path ({err})") from err


def yaml_value(text: str, path: Path, error: type[Exception]) -> Any:
    """The value of a YAML document; malformed YAML raises ``error`` naming the line."""
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        at = f" (line {mark.line + 1})" if mark is not None else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise error(f"{path}: not valid YAML{at}: {problem}") from err
    except (ValueError, TypeError, OverflowError) as err:
        # PyYAML's constructors raise these for well-formed but impossible values
        # ("!!int 1.5", "2001-02-30", integers of more than 4300 digits).
        raise error(f"{path}: not valid YAML: {err}; fix the value") from err
    except RecursionError as err:
        raise error(f"{path}: not valid YAML: nested too deeply") from err

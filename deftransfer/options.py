"""How an option is declared, once, for every place that sets it.

An option group is a frozen dataclass (:mod:`deftransfer.settings` holds them); each
field is made by :func:`option`, which records the option's default, its unit, one line
of help and how the command line spells it (:class:`Flag`). From that one declaration:

- the Python API's keywords are the dataclass's fields (``Settings(w_identity=0.01)``);
- a config file's keys are the field names (:func:`option_names`, :func:`from_mapping`);
- the CLI's flags are built by :func:`deftransfer.cli_options.add_options` from the
  fields' :class:`Flag` s, their help from :func:`option_help`;
- the Blender add-on's properties are made from the fields by
  :mod:`deftransfer.blender.option_properties` (for the groups the add-on takes).

Adding an option is adding a field (docs/development.md, "Adding an option").

>>> import dataclasses
>>> @dataclasses.dataclass(frozen=True)
... class Example:
...     scale: float = option(2.0, "how much bigger", unit="times",
...                           flags=(Flag("--scale", parse=float, metavar="S"),))
>>> [f.name for f in option_fields(Example)], option_help(option_fields(Example)[0])
(['scale'], 'how much bigger, in times (default 2)')
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Mapping
from typing import Any

from .errors import ConfigError, quoted

#: The key under which :func:`option` files its declaration in a field's metadata.
_KEY = "deftransfer.option"


@dataclasses.dataclass(frozen=True)
class Flag:
    """One command-line spelling of an option.

    Attributes
    ----------
    name : str
        The flag, such as ``"--w-closest"``.
    parse : callable, optional
        Text -> value; a ValueError's message (``"expected ..."``) is the usage error.
        Without it the flag is a switch that sets ``const``.
    const : object
        What a switch sets the option to.
    metavar, choices : optional
        As argparse's.
    repeat : bool
        The flag may be given again; the values (lists) are joined.
    help : str
        Its help, when it is not the option's (a switch such as ``--no-still``).
    """

    name: str
    parse: Callable[[str], Any] | None = None
    const: Any = True
    metavar: str | None = None
    choices: tuple[str, ...] | None = None
    repeat: bool = False
    help: str = ""


@dataclasses.dataclass(frozen=True)
class Declared:
    """What :func:`option` records of an option: its help, unit, flags and whether a
    config file may set it (``config``); ``shown`` is the default as help shows it (or
    per command, a mapping with None for the others); ``commands``, the commands whose
    command line has its flags (None: every command that takes its group)."""

    help: str
    unit: str = ""
    flags: tuple[Flag, ...] = ()
    config: bool = True
    shown: str | Mapping[str | None, str] | None = None
    commands: tuple[str, ...] | None = None

    def for_command(self, command: str | None) -> bool:
        """Whether ``command`` (None: any) has this option's flags."""
        return command is None or self.commands is None or command in self.commands


def option(default: Any = None, help: str = "", *, unit: str = "",
           flags: tuple[Flag, ...] = (), config: bool = True,
           shown: str | Mapping[str | None, str] | None = None,
           factory: Callable[[], Any] | None = None,
           commands: tuple[str, ...] | None = None) -> Any:
    """A field of an option group: its default (or a ``factory`` of it), one line of
    ``help``, its ``unit``, its command-line ``flags``, the ``commands`` that take them
    (default: every command that takes the group) and whether a config file's section
    may set it (``config``); ``shown`` replaces the default in the help."""
    metadata = {_KEY: Declared(help=help, unit=unit, flags=tuple(flags), config=config,
                               shown=shown, commands=commands)}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def declared(field: dataclasses.Field) -> Declared:
    """The declaration of an option field."""
    return field.metadata[_KEY]


def option_fields(group: type) -> tuple[dataclasses.Field, ...]:
    """The option fields of an option group (a dataclass class or instance)."""
    return tuple(f for f in dataclasses.fields(group) if _KEY in f.metadata)


def option_names(group: type, *, config: bool = False) -> tuple[str, ...]:
    """The option names of a group (with ``config``, those a config file may set)."""
    return tuple(f.name for f in option_fields(group) if not config or declared(f).config)


def default_text(value: Any) -> str:
    """A default as help shows it: ``0,10,50``, ``auto``, ``1e-06``.

    >>> default_text((0.0, 10.0)), default_text(0.05), default_text(True)
    ('0,10', '0.05', 'on')
    """
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, (tuple, list)):
        return ",".join(default_text(v) for v in value)
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def option_help(field: dataclasses.Field, command: str | None = None) -> str:
    """An option's line of help: what it is, its unit and its default (for ``command``)."""
    d = declared(field)
    text = d.help + (f", in {d.unit}" if d.unit else "")
    default = d.shown
    if isinstance(default, Mapping):
        default = default.get(command, default.get(None))
    if default is None and field.default is not dataclasses.MISSING and field.default is not None:
        default = default_text(field.default)
    return f"{text} (default {default})" if default else text


def from_mapping(group: type, values: Mapping[str, Any], where: str, what: str = "setting",
                 sep: str = ": "):
    """An option group from a config's mapping (unknown keys are an error that lists the
    known ones); the group's own checks raise ConfigError, prefixed with ``where`` and
    ``sep`` (``"."`` for ``output.fps: ...``)."""
    known = option_names(group, config=True)
    unknown = sorted(set(map(str, values)) - set(known))
    if unknown:
        raise ConfigError(f"{where}: unknown {what} {quoted(unknown[0])} (known: "
                          f"{', '.join(sorted(known))})")
    try:
        return group(**dict(values))
    except ConfigError as err:
        raise ConfigError(f"{where}{sep}{err}") from None


def replaced(options: Any, **changes: Any) -> Any:
    """A copy of an option group with the ``changes`` that are not None."""
    return dataclasses.replace(options, **{k: v for k, v in changes.items() if v is not None})


# --------------------------------------------------------------------------------------
# Text -> value, for the flags (a ValueError's message is the usage error)


def positive(text: str) -> float:
    """A positive number.

    >>> positive("0.5")
    0.5
    """
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"expected a positive number, got {text!r}") from None
    if not 0 < value < float("inf"):
        raise ValueError(f"expected a positive number, got {text!r}")
    return value


def count(text: str) -> int:
    """A whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"expected a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise ValueError(f"expected a whole number >= 1, got {text!r}")
    return value


def schedule(text: str) -> tuple[float, ...]:
    """Comma-separated weights.

    >>> schedule("0, 10,50")
    (0.0, 10.0, 50.0)
    """
    try:
        return tuple(float(v) for v in text.replace(" ", "").split(",") if v)
    except ValueError:
        raise ValueError(
            f"expected comma-separated weights like 0,10,50,250, got {text!r}") from None


def scale_or_auto(text: str) -> float | str:
    """A positive number or ``auto``."""
    if text == "auto":
        return text
    try:
        return positive(text)
    except ValueError:
        raise ValueError(f"expected a positive number or 'auto', got {text!r}") from None


def tolerance(text: str) -> float:
    """A number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{text!r} is not a number") from None
    if not 0 <= value < float("inf"):
        raise ValueError(f"{text!r}: expected a tolerance >= 0")
    return value


def vertex(text: str) -> int:
    """A 0-based vertex index."""
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"{text!r} is not a vertex index") from None
    if value < 0:
        raise ValueError(f"{text!r}: vertex indices are 0-based, not negative")
    return value


def vertex_pair(text: str) -> tuple[int, int]:
    """``S:T``, a source and a target vertex index."""
    parts = text.split(":")
    if len(parts) != 2:
        raise ValueError(f"{text!r}: expected SOURCE:TARGET vertex indices")
    return vertex(parts[0]), vertex(parts[1])


def listed(item: Callable[[str], Any]) -> Callable[[str], list]:
    """Text -> a comma-separated list of ``item`` s.

    >>> listed(vertex)("3, 4,")
    [3, 4]
    """

    def parse(text: str) -> list:
        return [item(v.strip()) for v in text.split(",") if v.strip()]

    return parse


def words(text: str) -> list[str]:
    """Text -> its comma-separated words (``glb,pc2``)."""
    return [v.strip() for v in text.split(",") if v.strip()]


def axis_turns(spec: str) -> list[tuple[int, float]]:
    """A rotation text such as ``x90``, ``y-90`` or ``x90,y180`` -> its turns, as
    (axis 0, 1 or 2, degrees) in the order written (the matrix:
    :func:`deftransfer.similarity.axis_rotation`).

    >>> axis_turns("x90, Y-45.5")
    [(0, 90.0), (1, -45.5)]

    Raises
    ------
    ConfigError
        A text that is not such a list.
    """
    turns = []
    for item in str(spec).split(","):
        match = re.fullmatch(r"\s*([xyzXYZ])\s*([+-]?\d+(?:\.\d*)?)\s*", item)
        if not match:
            raise ConfigError(
                f"rotation {quoted(spec)}: expected 'auto', 'markers', 'none' or turns about "
                "axes such as 'x90', 'y-90' or 'x90,y180'"
            )
        turns.append(("xyz".index(match[1].lower()), float(match[2])))
    return turns

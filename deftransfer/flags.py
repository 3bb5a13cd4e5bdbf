"""The command line's flags, made from the option groups' declarations.

Each option of a group (:mod:`deftransfer.settings`) names its flags (:class:`Flag`);
:func:`option_flags` adds them to a parser, :func:`given` reads back the options the
command line set, by name, ready for the group's constructor or
:class:`~deftransfer.settings.Given`.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable
from typing import Any

from .errors import ConfigError
from .options import Flag, declared, option_fields, option_help


def argparse_type(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """``parse`` with its ValueError as argparse's usage error (exit 2, one line)."""

    def convert(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None

    convert.__name__ = getattr(parse, "__name__", "value")  # argparse names it in errors
    return convert


def _dest(group: type, name: str, k: int) -> str:
    return f"option:{group.__name__}:{name}:{k}"


def option_flags(group: type, *, command: str | None = None) -> argparse.ArgumentParser:
    """A parent parser with the flags of every option of ``group`` that ``command``
    takes (the option's ``commands``; default: every option)."""
    parser = argparse.ArgumentParser(add_help=False)
    for field in option_fields(group):
        if not declared(field).for_command(command):
            continue
        for k, flag in enumerate(declared(field).flags):
            _add_flag(parser, flag, dest=_dest(group, field.name, k),
                      help=flag.help or option_help(field, command))
    return parser


def _add_flag(parser: argparse.ArgumentParser, flag: Flag, *, dest: str, help: str) -> None:
    if flag.parse is None:
        parser.add_argument(flag.name, action="store_const", const=flag.const, dest=dest,
                            default=None, help=help)
        return
    parser.add_argument(flag.name, type=argparse_type(flag.parse), dest=dest, default=None,
                        action="extend" if flag.repeat else "store", choices=flag.choices,
                        metavar=flag.metavar, help=help)


def given(args: argparse.Namespace, group: type) -> dict[str, Any]:
    """The options of ``group`` that the command line set, by name.

    An option with several flags (``--still``, ``--no-still``, ``--still-tolerance``)
    takes a flag's value over a switch's (``--still --still-tolerance 1e-4`` is that
    tolerance); a switch to off with any other of them is an error.
    """
    out = {}
    for field in option_fields(group):
        flags = declared(field).flags
        set_ = [(flag, getattr(args, _dest(group, field.name, k), None))
                for k, flag in enumerate(flags)]
        set_ = [(flag, value) for flag, value in set_ if value is not None]
        if not set_:
            continue
        off = [flag for flag, value in set_ if flag.parse is None and flag.const is False]
        if off and len(set_) > 1:
            others = [f.name for f in flags if f is not off[0]]
            also = f" (or {', '.join(others[1:])})" if len(others) > 1 else ""
            raise ConfigError(f"{off[0].name} and {others[0]}{also} contradict each other; "
                              "give one")
        valued = [value for flag, value in set_ if flag.parse is not None]
        out[field.name] = valued[-1] if valued else set_[-1][1]
    return out


def flags_of(options: Any, *, command: str | None = None) -> list[str]:
    """The command line that sets the options of the group ``options`` (an instance)
    that differ from the group's defaults, for ``command`` (its flags only): the inverse
    of :func:`given` (the Blender add-on's executable engine runs the CLI with them).

    A value a switch sets (``--no-still``) is that switch, any other is the option's first
    flag that takes a value, as its ``parse`` reads it back (numbers exactly: ``repr``).

    >>> from deftransfer.settings import Settings
    >>> flags_of(Settings(w_identity=0.01, w_closest=(0, 10)))
    ['--w-identity', '0.01', '--w-closest', '0.0,10.0']
    """
    out = []
    for field in option_fields(options):
        d = declared(field)
        value = getattr(options, field.name)
        default = (field.default_factory() if field.default is dataclasses.MISSING
                   else field.default)
        if not d.for_command(command) or _same(value, default):
            continue
        switch = [f for f in d.flags if f.parse is None and isinstance(value, bool)
                  and f.const is value]
        valued = [f for f in d.flags if f.parse is not None]
        if switch:
            out.append(switch[0].name)
        elif valued and value is not None:
            out += [valued[0].name, _flag_text(value)]
        else:
            raise ValueError(f"{field.name}={value!r}: no flag of the option says it")
    return out


def _same(a: Any, b: Any) -> bool:
    import numpy as np

    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b))
    return type(a) is type(b) and a == b


def _flag_text(value: Any) -> str:
    """A value as its flag's text: lists comma-separated, pairs of a (k, 2) array as
    ``S:T``, numbers by ``repr`` (so they parse back exactly)."""
    if hasattr(value, "ndim") and value.ndim == 2:
        return ",".join(":".join(map(str, row)) for row in value.tolist())
    if isinstance(value, (tuple, list)) or hasattr(value, "ndim"):
        return ",".join(_flag_text(v) for v in (value.tolist() if hasattr(value, "ndim")
                                                else value))
    return repr(value) if isinstance(value, float) else str(value)

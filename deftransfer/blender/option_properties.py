"""The add-on's options, made from the option groups' declarations (no bpy here).

Each option the add-on takes is one property of ``scene.deftransfer.options`` with the
option's name; :func:`properties` says what kind of property each is (:mod:`.props`
makes them in Blender), :func:`options_from` reads the properties back as the option
groups the engines take: the library's keywords, or the CLI's flags
(:func:`deftransfer.flags.flags_of`) for the executable. So an option added to a group
below appears in the panel with no code here.

The kind follows from the declaration: a number or a switch by its default's type, a
choice of the flag's ``choices``; an option only switches set (``--contacts``,
``--no-contacts``, default unset) is a choice of Default, On and Off; anything else (a
list, vertex pairs, turns) is the flag's own text (``0,10,50``, ``S:T,S:T``), read by
the flag's ``parse``, empty for the default.

The add-on takes :class:`~deftransfer.settings.Settings` (the correspondence's
weights and solver; recorded in it, so the transfer uses them too) and
:class:`~deftransfer.settings.Constraints` (the transfer's). Left out:
``Constraints.rigid`` and ``not_rigid`` (they name parts, materials or groups, which
the add-on's meshes do not carry yet); :class:`~deftransfer.settings.TransferOptions`
(``pose_scale``: the poses are the source's own mesh, in its units; ``solver`` and
``pair_weight`` are the Settings' options of those names, which the correspondence
records); :class:`~deftransfer.settings.OutputOptions` (the add-on writes shape keys and
a point cache itself; ``shapes`` is which button is pressed).
:class:`~deftransfer.settings.TemplateOptions` (``deftransfer arkit``'s ``names``) are
the ARKit button's own properties, made the same way (:func:`template_properties`,
read back by :func:`template_from`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

from deftransfer.errors import ConfigError
from deftransfer.options import count, declared, default_text, option_fields, option_help
from deftransfer.settings import Constraints, Settings, TemplateOptions

#: The groups the add-on takes, and the options of each it leaves out (see above).
GROUPS: tuple[tuple[type, tuple[str, ...]], ...] = (
    (Settings, ()),
    (Constraints, ("rigid", "not_rigid")),
)

#: A choice of an option only switches set: its items' identifiers.
DEFAULT, ON, OFF = "DEFAULT", "ON", "OFF"


@dataclasses.dataclass(frozen=True)
class Property:
    """One option as a Blender property.

    ``kind``: "bool", "int", "float", "enum" (``items``: the flag's choices), "switch"
    (Default / On / Off) or "text" (the flag's text, ``parse`` reads it); ``default`` is
    the property's; ``name`` the option's, ``label`` and ``description`` what the panel
    shows.
    """

    group: type
    name: str
    kind: str
    default: Any
    label: str
    description: str
    items: tuple[str, ...] = ()
    parse: Callable[[str], Any] | None = None
    minimum: int | None = None


def properties(group: type, leave_out: tuple[str, ...] = ()) -> tuple[Property, ...]:
    """The properties of the options of ``group`` (an option group) but ``leave_out``."""
    out = []
    for field in option_fields(group):
        if field.name not in leave_out:
            out.append(_property(group, field))
    return tuple(out)


def addon_properties() -> tuple[Property, ...]:
    """The add-on's option properties (:data:`GROUPS`), in the panel's order."""
    return tuple(p for group, left in GROUPS for p in properties(group, left))


def _property(group: type, field: dataclasses.Field) -> Property:
    d = declared(field)
    default = field.default_factory() if field.default is dataclasses.MISSING else field.default
    label = field.name.replace("_", " ").capitalize()
    valued = [f for f in d.flags if f.parse is not None]
    switches = [f for f in d.flags if f.parse is None]
    base = dict(group=group, name=field.name, label=label, description=option_help(field))
    if isinstance(default, bool):
        return Property(kind="bool", default=default, **base)
    if isinstance(default, int):
        counts = bool(valued) and valued[0].parse is count
        return Property(kind="int", default=default, minimum=1 if counts else None, **base)
    if isinstance(default, float):
        return Property(kind="float", default=default, **base)
    if isinstance(default, str) and valued and valued[0].choices:
        return Property(kind="enum", default=default, items=tuple(valued[0].choices), **base)
    if default is None and switches:
        return Property(kind="switch", default=DEFAULT, items=(DEFAULT, ON, OFF), **base)
    if not valued:
        raise TypeError(f"{group.__name__}.{field.name}: no flag to read its text")
    flag = valued[0]
    text = "" if default is None or not len(default) else default_text(default)
    help_ = f"{base.pop('description')}; as {flag.name} {flag.metavar or ''}".rstrip()
    return Property(kind="text", default=text, parse=flag.parse, description=help_, **base)


def options_from(values: Mapping[str, Any]) -> tuple[Settings, Constraints]:
    """The Settings and Constraints the add-on's properties say (``values``: each
    property's value by name, as Blender holds it).

    Raises
    ------
    ConfigError
        A text does not read as its flag, or a group's check refuses a value; the message
        names the option.
    """
    settings, constraints = (_group_from(group, left, values, "the panel's options")
                             for group, left in GROUPS)
    return settings, constraints


def template_properties() -> tuple[Property, ...]:
    """The ARKit button's properties: one per option of
    :class:`~deftransfer.settings.TemplateOptions`."""
    return properties(TemplateOptions)


def template_from(values: Mapping[str, Any]) -> TemplateOptions:
    """The TemplateOptions the ARKit button's properties say (``values`` by name); a
    ConfigError as :func:`options_from`'s."""
    return _group_from(TemplateOptions, (), values, "the ARKit button's options")


def _group_from(group: type, leave_out: tuple[str, ...], values: Mapping[str, Any],
                where: str) -> Any:
    """The option group ``group`` the properties of its options (but ``leave_out``) say."""
    given = {}
    for p in properties(group, leave_out):
        value = _value(p, values[p.name], where)
        if value is not None:
            given[p.name] = value
    try:
        return group(**given)
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}") from None


def _value(p: Property, raw: Any, where: str) -> Any:
    """A property's value as its option's (None: the option's default)."""
    if p.kind == "float":
        import numpy as np

        return float(str(np.float32(raw)))  # Blender's float32, as it shows it: 0.01
    if p.kind == "switch":
        return {DEFAULT: None, ON: True, OFF: False}[raw]
    if p.kind == "text":
        text = str(raw).strip()
        if not text:
            return None
        try:
            return p.parse(text)
        except ValueError as err:
            raise ConfigError(f"{where}: {p.name}: {err}") from None
    return raw


def defaults() -> dict[str, Any]:
    """Every property's default, by name (the panel as the add-on is installed)."""
    return {p.name: p.default for p in addon_properties()}

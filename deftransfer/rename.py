"""Shape names between naming conventions: ``eyeBlink_L`` (ICT FaceKit, Audio2Face) and
``eyeBlinkLeft`` (ARKit), or a user's own mapping.

A blendshape set keeps its names and order through every output (glb morph targets,
npz, Blender shape keys, OBJ files); ``--rename`` changes the names on the way, before
anything is written, so a bad mapping writes nothing.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence

from .errors import ConfigError, quoted

#: The built-in conventions ``--rename`` takes by name: ``arkit`` turns ``_L``/``_R``
#: suffixes into ``Left``/``Right`` (ICT, Audio2Face -> ARKit), ``ict`` the other way.
RENAME_RULES = ("arkit", "ict")

_SUFFIX = re.compile(r"^(.+?)_(L|R)$")
_SIDE = re.compile(r"^(.+?)(Left|Right)$")


def renamed_shape(name: str, rule: str) -> str:
    """``name`` in the convention ``rule`` (one of :data:`RENAME_RULES`); names without a
    side stay as they are.

    Examples
    --------
    >>> renamed_shape("eyeBlink_L", "arkit"), renamed_shape("mouthSmileRight", "ict")
    ('eyeBlinkLeft', 'mouthSmile_R')
    >>> renamed_shape("jawOpen", "arkit")
    'jawOpen'
    """
    if rule == "arkit":
        match = _SUFFIX.match(name)
        return f"{match[1]}{'Left' if match[2] == 'L' else 'Right'}" if match else name
    match = _SIDE.match(name)
    return f"{match[1]}_{match[2][0]}" if match else name


def renamed_shapes(names: Sequence[str], rename: str | Mapping[str, str],
                   where: str = "--rename") -> tuple[str, ...]:
    """The shapes ``names`` renamed, in their order: by a rule of :data:`RENAME_RULES`, or
    by a mapping ``{old: new}`` (names it does not mention stay).

    Raises
    ------
    ConfigError
        An unknown rule, a mapping that names a shape there is not, or two shapes that
        would end up with one name (``where`` names the file or option in the message).

    Examples
    --------
    >>> renamed_shapes(["eyeBlink_L", "jawOpen"], "arkit")
    ('eyeBlinkLeft', 'jawOpen')
    >>> renamed_shapes(["a", "b"], {"a": "b"})  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    deftransfer.errors.ConfigError: --rename: shapes 'a' and 'b' would both be named 'b'; ...
    """
    if isinstance(rename, str):
        if rename not in RENAME_RULES:
            raise ConfigError(f"{where}: expected {' or '.join(RENAME_RULES)} or a YAML file "
                              f"mapping old names to new ones, found {quoted(rename)}")
        out = [renamed_shape(name, rename) for name in names]
    else:
        missing = [old for old in rename if old not in set(names)]
        if missing:
            shown = ", ".join(list(names)[:8]) + (", ..." if len(names) > 8 else "")
            raise ConfigError(f"{where}: no shape is named {quoted(missing[0])} (the shapes: "
                              f"{shown}); fix or remove its entry")
        out = [rename.get(name, name) for name in names]
    first: dict[str, str] = {}
    for old, new in zip(names, out, strict=True):
        if new in first:
            raise ConfigError(f"{where}: shapes {quoted(first[new])} and {quoted(old)} would both "
                              f"be named {quoted(new)}; give each a name of its own")
        first[new] = old
    return tuple(out)

"""Error types. Every error a user can cause is a :class:`DeftransferError`.

Each kind is also a :class:`ValueError`, so callers that only know the standard
library still catch them. The CLI prints ``deftransfer: error: <message>`` for
these and nothing else; any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

import contextlib
import re
import reprlib
import warnings
from collections.abc import Iterator

# Characters that would act on a terminal or reorder text instead of showing:
# C0 and C1 controls (escape sequences, carriage return, newline, tab), DEL,
# bidirectional overrides and isolates, line and paragraph separators, and the
# lone surrogates that stand for undecodable bytes in file names.
_UNPRINTABLE = re.compile(
    "[\x00-\x1f\x7f-\x9f\u061c\u200e\u200f\u2028-\u202e\u2066-\u2069\ud800-\udfff]"
)

#: Quoted input (a line of a file, a value) is cut to this many characters in messages.
QUOTE_LIMIT = 80


_NAMED = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}


def _escaped(match: re.Match) -> str:
    char = match.group()
    code = ord(char)
    if char in _NAMED:
        return _NAMED[char]
    if 0xDC80 <= code <= 0xDCFF:  # an undecodable byte of a file name (surrogateescape)
        return f"\\x{code - 0xDC00:02x}"
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def printable(text: object) -> str:
    r"""``text`` with every control character shown as an escape, on one line.

    File names and input quoted in messages pass through this, so a name holding
    a terminal escape sequence, a newline or a bidirectional override prints as
    what it is instead of acting on the terminal.

    Examples
    --------
    >>> print(printable("pose\x1b[2J\n.obj"))
    pose\x1b[2J\n.obj
    """
    return _UNPRINTABLE.sub(_escaped, str(text))


def quoted(value: object, limit: int = QUOTE_LIMIT) -> str:
    """Input quoted for a message: in quotes if text, escaped, cut to ``limit`` characters.

    Structures are shown by :mod:`reprlib` (a few items per level, a few levels),
    so quoting a huge or self-similar YAML value costs next to nothing.

    Examples
    --------
    >>> print(quoted("v 1 2"))
    'v 1 2'
    >>> print(quoted("f" + " 1" * 100, limit=20))
    'f 1 1 1 1 1 1 1 1 1 …' (201 characters)
    >>> print(quoted([[1, 2]] * 100))
    [[1, 2], [1, 2], [1, 2], [1, 2], [1, 2], [1, 2], ...]
    """
    if isinstance(value, (bytes, bytearray)):
        size, text = len(value), bytes(value[: limit + 1]).decode("utf-8", "replace")
    elif isinstance(value, str):
        size, text = len(value), value[: limit + 1]
    else:
        text = _REPR.repr(value)
        return printable(text[:limit] + ("…" if len(text) > limit else ""))
    text = printable(text[:limit] + ("…" if size > limit else ""))
    text = "'" + text.replace("'", "\\'") + "'"
    return text + (f" ({size} characters)" if size > limit else "")


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxtuple, _REPR.maxdict, _REPR.maxset = 3, 6, 6, 6, 6
_REPR.maxstring = _REPR.maxother = _REPR.maxlong = QUOTE_LIMIT


class DeftransferError(ValueError):
    """Base class of all errors caused by input (files, arguments, settings).

    ``parameter`` names the library argument that the user can change to fix the
    problem (e.g. ``"out_dir"``); the message itself never names a command-line
    flag, the CLI adds its own (``--out``) from this. The message is shown with
    control characters escaped (see :func:`printable`).
    """

    def __init__(self, *args: object, parameter: str | None = None) -> None:
        super().__init__(*args)
        self.parameter = parameter

    def __str__(self) -> str:
        return printable(super().__str__())


class MeshError(DeftransferError):
    """A mesh file or mesh array is missing, unreadable or malformed."""


class MarkerError(DeftransferError):
    """A marker file or marker list is malformed or does not fit the meshes."""


class ConfigError(DeftransferError):
    """A config or settings file, or a command-line value, is malformed."""


class PoseError(DeftransferError):
    """A pose does not fit the source reference (vertex count, connectivity, values)."""


class CorrespondenceError(DeftransferError):
    """A correspondence file is corrupt, from another version, or for other meshes."""


class OutputError(DeftransferError):
    """An output folder or file cannot be created or written."""


class SolverError(DeftransferError):
    """A linear system cannot be solved (e.g. a part of a mesh is not anchored)."""


class DeftransferWarning(UserWarning):
    """Something the user should know; the result is still written (e.g. a pose scale mismatch).

    Its message is shown with control characters escaped, as errors' are.
    """

    def __str__(self) -> str:
        return printable(super().__str__())



@contextlib.contextmanager
def caught_warnings() -> Iterator[list[str]]:
    """Collect the block's :class:`DeftransferWarning` messages, each time one is warned,
    for a caller that shows them itself (a batch's summary, Blender's report); any other
    warning is warned again as it came.

    Examples
    --------
    >>> with caught_warnings() as messages:
    ...     warnings.warn(DeftransferWarning("pose 3 is still"))
    >>> messages
    ['pose 3 is still']
    """
    messages: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DeftransferWarning)
        yield messages
    for w in caught:
        if issubclass(w.category, DeftransferWarning):
            messages.append(str(w.message))
        else:  # not ours: pass it on
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)

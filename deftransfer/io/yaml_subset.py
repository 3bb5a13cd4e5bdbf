"""A reader of the YAML that deftransfer's marker files and configs are written in, for a
Python without PyYAML (a stock Blender's): :func:`subset_yaml_value`.

It reads what PyYAML's safe loader reads, to the same values, for this subset of YAML 1.1:
block mappings and sequences (indentation, sequences level with their key), flow
collections (``[...]``, ``{...}``, over several lines too), plain, single- and
double-quoted scalars (folded over lines as YAML folds them), comments, one document
(``---`` and ``...`` around it), and the YAML 1.1 types of plain scalars: null, booleans,
integers (``0x``, ``0b``, octal ``0...``, ``_`` separators and base 60: ``1:2`` is 62,
which is why marker strings are quoted), floats and dates. Tabs outside quotes are refused
as PyYAML refuses them. Anchors and aliases (``&``, ``*``), tags (``!``), block scalars
(``|``, ``>``), complex keys (``?``) and directives (``%``) are not read: they raise
:class:`YamlSubsetError` saying so. No file is longer than the input limit of its kind
(:mod:`deftransfer.io.files`) and nothing expands, so the work is linear in the text.

The regular expressions of the types are those of the YAML 1.1 type repository
(yaml.org/type: int, float, bool, null, timestamp).
"""

from __future__ import annotations

import datetime
import re
from typing import Any


class YamlSubsetError(Exception):
    """Text that is not YAML of the subset: ``problem`` found on 0-based ``line``."""

    def __init__(self, problem: str, line: int) -> None:
        super().__init__(f"line {line + 1}: {problem}")
        self.problem, self.line = problem, line


_INT = re.compile(r"""[-+]?0b[0-1_]+|[-+]?0[0-7_]+|[-+]?(?:0|[1-9][0-9_]*)
                      |[-+]?0x[0-9a-fA-F_]+|[-+]?[1-9][0-9_]*(?::[0-5]?[0-9])+""", re.X)
_FLOAT = re.compile(r"""[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+][0-9]+)?
                        |\.[0-9_]+(?:[eE][-+][0-9]+)?
                        |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
                        |[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN)""", re.X)
_BOOL = {**dict.fromkeys(("yes", "Yes", "YES", "true", "True", "TRUE", "on", "On", "ON"), True),
         **dict.fromkeys(("no", "No", "NO", "false", "False", "FALSE", "off", "Off", "OFF"),
                         False)}
_NULL = ("", "~", "null", "Null", "NULL")
_DATE = re.compile(r"([0-9]{4})-([0-9]{2})-([0-9]{2})")
_TIMESTAMP = re.compile(r"[0-9]{4}-[0-9]{1,2}-[0-9]{1,2}(?:[Tt]|[ \t]+)[0-9]")

#: Characters that cannot start a plain scalar, with what they start (None: reserved).
_NOT_READ = {"&": "anchors (&name)", "*": "aliases (*name)", "!": "tags (!tag)",
             "|": "block scalars (|)", ">": "folded block scalars (>)",
             "?": "complex keys (?)", "%": "directives (%)", "@": None, "`": None}
_FLOW_INDICATORS = ",[]{}"
_ESCAPES = {"0": "\0", "a": "\a", "b": "\b", "t": "\t", "\t": "\t", "n": "\n", "v": "\v",
            "f": "\f", "r": "\r", "e": "\x1b", " ": " ", '"': '"', "/": "/", "\\": "\\",
            "N": "\x85", "_": "\xa0", "L": "\u2028", "P": "\u2029"}
_HEX_ESCAPES = {"x": 2, "u": 4, "U": 8}
_TAB = "found character '\\t' that cannot start any token"


def _sexagesimal(text: str, number: type) -> Any:
    value = 0
    for part in text.split(":"):
        value = value * 60 + number(part)
    return value


def _int(text: str) -> int:
    text = text.replace("_", "")
    sign = -1 if text[0] == "-" else 1
    text = text.lstrip("+-")
    if text == "0":
        return 0
    if text.startswith("0b"):
        return sign * int(text[2:], 2)
    if text.startswith("0x"):
        return sign * int(text[2:], 16)
    if text[0] == "0":
        return sign * int(text, 8)
    if ":" in text:
        return sign * _sexagesimal(text, int)
    return sign * int(text)  # a ValueError past Python's digit limit, as PyYAML gives


def _float(text: str) -> float:
    text = text.replace("_", "").lower()
    sign = -1.0 if text[0] == "-" else 1.0
    text = text.lstrip("+-")
    if text == ".inf":
        return sign * float("inf")
    if text == ".nan":
        return float("nan")
    if ":" in text:
        return sign * _sexagesimal(text, float)
    return sign * float(text)


def resolved(text: str) -> Any:
    """The value of a plain scalar, typed as YAML 1.1 types it.

    Raises
    ------
    ValueError
        An impossible value (a date such as 2001-02-30, an integer of more digits than
        Python converts), as PyYAML's constructors raise it.

    Examples
    --------
    >>> [resolved(t) for t in ("12", "1:2", "0x1f", "1.5", "yes", "~", "1e3", "12:40 ")]
    [12, 62, 31, 1.5, True, None, '1e3', '12:40 ']
    """
    if text in _NULL:
        return None
    if text in _BOOL:
        return _BOOL[text]
    if _INT.fullmatch(text):
        return _int(text)
    if _FLOAT.fullmatch(text):
        return _float(text)
    date = _DATE.fullmatch(text)
    if date:
        return datetime.date(*map(int, date.groups()))
    if _TIMESTAMP.match(text):
        raise ValueError(f"{text}: timestamps with a time are not read without PyYAML")
    return text


class _Reader:
    """One pass over the text; ``i`` is the position, every method leaves it just past
    what it read (on that line: the line break is left for :meth:`next_content`)."""

    def __init__(self, text: str, max_depth: int) -> None:
        self.s = text.lstrip("\ufeff").replace("\r\n", "\n").replace("\r", "\n")
        self.n, self.i, self.depth, self.max_depth = len(self.s), 0, 0, max_depth

    # Positions and errors -----------------------------------------------------------

    def error(self, problem: str, at: int | None = None) -> YamlSubsetError:
        return YamlSubsetError(problem, self.s.count("\n", 0, self.i if at is None else at))

    def peek(self, k: int = 0) -> str:
        return self.s[self.i + k] if self.i + k < self.n else ""

    def column(self) -> int:
        return self.i - (self.s.rfind("\n", 0, self.i) + 1)

    def blank_before(self) -> bool:
        return not self.s[self.s.rfind("\n", 0, self.i) + 1:self.i].strip(" ")

    def ends_word(self, k: int) -> bool:
        """True if the character ``k`` ahead is a space, a line break or the end."""
        return self.peek(k) in ("", " ", "\n")

    def document_marker(self) -> bool:
        return (self.column() == 0 and self.s.startswith(("---", "..."), self.i)
                and self.ends_word(3))

    def deeper(self) -> None:
        self.depth += 1
        if self.depth > self.max_depth:
            raise RecursionError

    def found(self) -> str:
        ch = self.peek()
        return "'<stream end>'" if not ch else "'<line end>'" if ch == "\n" else repr(ch)

    # Spaces, comments, lines -------------------------------------------------------

    def skip_spaces(self) -> None:
        while self.peek() == " ":
            self.i += 1
        if self.peek() == "\t":
            raise self.error(_TAB)

    def skip_comment(self) -> None:
        if self.peek() == "#":
            end = self.s.find("\n", self.i)
            self.i = self.n if end < 0 else end

    def end_of_line(self, what: str) -> None:
        """Only spaces and a comment may follow ``what`` on its line."""
        self.skip_spaces()
        self.skip_comment()
        if self.peek() not in ("", "\n"):
            raise self.error(f"expected the end of the line after {what}, but found "
                             f"{self.found()}")

    def next_content(self) -> bool:
        """Move to the first character of the next line with content (True), or to the
        end or a document marker (False); stays where it is at such a character."""
        while True:
            if self.i >= self.n:
                return False
            if self.peek() == "\n":
                self.i += 1
                self.skip_spaces()
                continue
            if self.peek() == "#":
                self.skip_comment()
                continue
            if not self.blank_before():
                raise self.error(f"expected the end of the line, but found {self.found()}")
            return not self.document_marker()

    def skip_flow_space(self) -> None:
        """Spaces, line breaks and comments inside a flow collection."""
        while True:
            self.skip_spaces()
            if self.peek() == "#":
                self.skip_comment()
            elif self.peek() == "\n":
                self.i += 1
            else:
                return

    # Scalars ----------------------------------------------------------------------

    def refuse_unread(self) -> None:
        ch = self.peek()
        if ch in _NOT_READ:
            what = _NOT_READ[ch]
            if what is None:
                raise self.error(f"found character {ch!r} that cannot start any token")
            raise self.error(f"{what} are YAML that deftransfer reads only with PyYAML; "
                             "write the value out, or install PyYAML")

    def quoted(self) -> str:
        """A single- or double-quoted scalar, its line breaks folded."""
        quote, start = self.peek(), self.i
        self.i += 1
        out: list[str] = []
        while True:
            ch = self.peek()
            if not ch:
                raise self.error("found unexpected end of stream (a quoted scalar that "
                                 f"starts on line {self.s.count(chr(10), 0, start) + 1} "
                                 "is not closed)")
            if ch == quote:
                if quote == "'" and self.peek(1) == "'":
                    out.append("'")
                    self.i += 2
                    continue
                self.i += 1
                return "".join(out)
            if ch == "\\" and quote == '"':
                out.append(self.escape())
            elif ch in " \t\n":
                out.append(self.folded_space())
            else:
                out.append(ch)
                self.i += 1

    def escape(self) -> str:
        code = self.peek(1)
        if code in _ESCAPES:
            self.i += 2
            return _ESCAPES[code]
        if code in _HEX_ESCAPES:
            digits = self.s[self.i + 2:self.i + 2 + _HEX_ESCAPES[code]]
            if len(digits) != _HEX_ESCAPES[code] or not re.fullmatch(r"[0-9A-Fa-f]+", digits):
                raise self.error(f"expected escape sequence of {_HEX_ESCAPES[code]} "
                                 f"hexadecimal numbers, but found {digits!r}")
            self.i += 2 + len(digits)
            return chr(int(digits, 16))
        if code == "\n":  # an escaped line break joins the lines
            self.i += 2
            while self.peek() in (" ", "\t"):
                self.i += 1
            return ""
        raise self.error(f"found unknown escape character {code!r}")

    def folded_space(self) -> str:
        """Spaces and line breaks inside a quoted scalar: spaces within a line are kept,
        one line break is a space, k > 1 are k - 1 line breaks."""
        start = self.i
        while self.peek() in (" ", "\t"):
            self.i += 1
        if self.peek() != "\n":
            return self.s[start:self.i]
        breaks = 0
        while self.peek() in (" ", "\t", "\n"):
            breaks += self.peek() == "\n"
            self.i += 1
        return " " if breaks == 1 else "\n" * (breaks - 1)

    def plain_chunk(self, flow: bool) -> str:
        """The rest of a plain scalar on this line (stripped)."""
        start = self.i
        while True:
            ch = self.peek()
            if ch in ("", "\n"):
                break
            if ch == ":" and (self.ends_word(1) or flow and self.peek(1) in _FLOW_INDICATORS):
                break
            if ch == "#" and self.s[self.i - 1] == " ":
                break
            if flow and ch in _FLOW_INDICATORS:
                break
            if ch == "\t":
                raise self.error(_TAB)
            self.i += 1
        return self.s[start:self.i].rstrip(" ")

    def plain(self, *, flow: bool, parent_indent: int) -> str:
        """A plain scalar, with the lines that continue it (in a block: those indented
        more than ``parent_indent``) folded in."""
        self.refuse_unread()
        text = self.plain_chunk(flow)
        while self.peek() == "\n":
            back = self.i
            breaks = 0
            while self.peek() in (" ", "\n"):
                breaks += self.peek() == "\n"
                self.i += 1
            ch = self.peek()
            ends = (not ch or ch == "#" or (flow and ch in _FLOW_INDICATORS + ":")
                    or ch == "\t" or (not flow and (self.column() <= parent_indent
                                                    or self.document_marker())))
            if ends:
                self.i = back
                break
            if not flow and ch == "-" and self.ends_word(1):
                raise self.error("sequence entries are not allowed here")
            chunk = self.plain_chunk(flow)
            text += (" " if breaks == 1 else "\n" * (breaks - 1)) + chunk
            if not flow and self.peek() == ":":
                raise self.error("mapping values are not allowed here")
        return text

    # Flow collections -------------------------------------------------------------

    def flow_node(self) -> Any:
        ch = self.peek()
        if ch == "[":
            return self.flow_sequence()
        if ch == "{":
            return self.flow_mapping()
        if ch in ("'", '"'):
            return self.quoted()
        if ch in "]},":
            return None  # an empty node
        return resolved(self.plain(flow=True, parent_indent=-1))

    def flow_key(self) -> Any:
        if self.peek() in "[{":
            raise self.error("found a collection as a mapping key (unhashable)")
        return self.flow_node()

    def flow_value(self) -> Any:
        """After a key: ``: value`` (None when there is no ``:`` or no value)."""
        self.skip_flow_space()
        if self.peek() != ":":
            return None
        self.i += 1
        self.skip_flow_space()
        return None if self.peek() in (",", "]", "}") else self.flow_node()

    def flow_entries(self, close: str, entry) -> None:
        self.deeper()
        self.i += 1
        while True:
            self.skip_flow_space()
            if self.peek() == close:
                break
            entry()
            self.skip_flow_space()
            if self.peek() == ",":
                self.i += 1
            elif self.peek() != close:
                raise self.error(f"expected ',' or '{close}', but got {self.found()}")
        self.i += 1
        self.depth -= 1

    def flow_sequence(self) -> list:
        out: list = []

        def entry() -> None:
            single = self.peek() not in "[{"
            key = self.flow_node()
            self.skip_flow_space()
            if single and self.peek() == ":":  # [a: 1] is [{a: 1}]
                out.append({key: self.flow_value()})
            else:
                out.append(key)

        self.flow_entries("]", entry)
        return out

    def flow_mapping(self) -> dict:
        out: dict = {}

        def entry() -> None:
            key = self.flow_key()
            out[key] = self.flow_value()

        self.flow_entries("}", entry)
        return out

    # Block collections ------------------------------------------------------------

    def key_here(self) -> bool:
        """True if a mapping key (a scalar and ``:``) starts here; moves nowhere."""
        back = self.i
        try:
            if self.peek() in ("'", '"'):
                self.quoted()
                self.skip_spaces()
            elif self.peek() in "[{" or self.peek() in _NOT_READ:
                return False
            else:
                self.plain_chunk(flow=False)
            return self.peek() == ":" and self.ends_word(1)
        except YamlSubsetError:
            return False
        finally:
            self.i = back

    def block_node(self, parent_indent: int, *, in_mapping: bool = False) -> Any:
        """The node after a key's ``:``, an entry's ``-`` or the document's start: on
        this line, or on the lines below indented more than ``parent_indent`` (a
        sequence may stand level with its key)."""
        self.skip_spaces()
        self.skip_comment()
        if self.peek() not in ("", "\n"):  # on this line: no mapping or sequence after a key
            return self.block_at(self.column(), parent_indent, compact=not in_mapping)
        if not self.next_content():
            return None
        indent = self.column()
        level = (in_mapping and indent == parent_indent and self.peek() == "-"
                 and self.ends_word(1))
        if level:
            return self.block_sequence(indent, level=True)
        return self.block_at(indent, parent_indent) if indent > parent_indent else None

    def block_at(self, indent: int, parent_indent: int, *, compact: bool = True) -> Any:
        """The node that starts here, at column ``indent``; ``compact``: a mapping or a
        sequence may start here (not on a key's line)."""
        ch = self.peek()
        if ch == "-" and self.ends_word(1):
            if not compact:
                raise self.error("sequence entries are not allowed here")
            return self.block_sequence(indent)
        if self.key_here():
            if not compact:
                raise self.error("mapping values are not allowed here")
            return self.block_mapping(indent)
        if ch in "[{":
            value = self.flow_node()
            self.end_of_line("a flow collection")
            return value
        if ch in ("'", '"'):
            value = self.quoted()
            self.end_of_line("a quoted scalar")
            return value
        value = resolved(self.plain(flow=False, parent_indent=parent_indent))
        if self.peek() == ":":
            raise self.error("mapping values are not allowed here")
        return value

    def block_sequence(self, indent: int, *, level: bool = False) -> list:
        """The entries at column ``indent``; ``level``: the value of a key in the same
        column (another key there ends it)."""
        self.deeper()
        out = []
        while True:
            self.i += 1  # the "-"
            out.append(self.block_node(indent))
            if not self.next_content() or self.column() < indent:
                break
            if self.column() > indent:
                raise self.error("this line is indented more than the sequence's entries "
                                 "above it; indent it as they are")
            if not (self.peek() == "-" and self.ends_word(1)):
                if level:
                    break
                raise self.error(f"expected <block end>, but found {self.found()} (a "
                                 "sequence entry, '- ', or less indentation)")
        self.depth -= 1
        return out

    def block_mapping(self, indent: int) -> dict:
        self.deeper()
        out: dict = {}
        while True:
            if not self.key_here():
                raise self.error("could not find expected ':' (a 'key: value' line)")
            if self.peek() in ("'", '"'):
                key = self.quoted()
                self.skip_spaces()
            else:
                key = resolved(self.plain_chunk(flow=False))
            self.i += 1  # the ":"
            out[key] = self.block_node(indent, in_mapping=True)
            if not self.next_content() or self.column() < indent:
                break
            if self.column() > indent:
                raise self.error("this line is indented more than the keys above it; "
                                 "indent it as they are")
            if self.peek() == "-" and self.ends_word(1):
                raise self.error("expected <block end>, but found '-' (a sequence entry "
                                 "among the keys of a mapping)")
        self.depth -= 1
        return out

    # The document -----------------------------------------------------------------

    def document(self) -> Any:
        self.skip_spaces()
        self.skip_comment()
        value = None
        if self.next_content():
            value = self.block_at(self.column(), -1)
        elif self.s.startswith("---", self.i):
            self.i += 3
            value = self.block_node(-1)
        self.next_content()
        if self.s.startswith("...", self.i) and self.document_marker():
            self.i += 3
            self.end_of_line("'...'")
            self.next_content()
        if self.i < self.n:
            if self.s.startswith("---", self.i):
                raise self.error("expected a single document in the stream, but found "
                                 "another document")
            raise self.error(f"expected the end of the document, but found {self.found()}")
        return value


def subset_yaml_value(text: str, max_depth: int = 100) -> Any:
    """The value of ``text``, a YAML document of the subset (see the module notes), as
    PyYAML's safe loader gives it.

    Raises
    ------
    YamlSubsetError
        Not YAML, or YAML beyond the subset; with the line and the problem.
    ValueError
        An impossible value (see :func:`resolved`).
    RecursionError
        Collections nested more than ``max_depth`` deep.

    Examples
    --------
    >>> subset_yaml_value('markers:\\n  - "12:40"  # the nose\\n  - [3, 7]\\n')
    {'markers': ['12:40', [3, 7]]}
    """
    return _Reader(text, max_depth).document()

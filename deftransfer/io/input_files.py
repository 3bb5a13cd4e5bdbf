"""Reading a file's bytes or YAML, with errors that name the file and the fix.

Input limits live here: only regular files are read (a FIFO, a device such as
``/dev/zero`` or a socket is refused at once instead of hanging or reading
forever), each file at most :data:`MAX_INPUT_BYTES` for its kind, and a YAML
file may stand for at most :data:`MAX_YAML_VALUES` values once its aliases
(``*name``) are expanded, so a few lines cannot expand into gigabytes (the
"billion laughs"), in memory or in an error message.
"""

from __future__ import annotations

import hashlib
import os
import stat
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from ..errors import QUOTE_LIMIT, printable, quoted

#: Largest file read, by kind (bytes; other kinds: 1 GiB). A mesh of ten million
#: triangles is about 0.6 GiB of OBJ; marker, config, settings and material files
#: are a few kilobytes, and PyYAML needs about 5 s and 90 MiB per MiB of YAML.
#: ``DEFTRANSFER_MAX_INPUT_MB`` (a size in MiB) replaces every limit. An npz archive's
#: arrays, decompressed, are held to its kind's limit too (:func:`deftransfer.io.npz.npz_arrays`).
MAX_INPUT_BYTES = {"mesh": 1 << 30, "marker": 1 << 20, "YAML": 1 << 20, "material": 1 << 20}
_DEFAULT_LIMIT = 1 << 30  # pose caches (glb, PC2, MDD, npz) are mesh-sized
LIMIT_VARIABLE = "DEFTRANSFER_MAX_INPUT_MB"

_KINDS = {stat.S_IFIFO: "a FIFO (named pipe)", stat.S_IFCHR: "a character device",
          stat.S_IFBLK: "a block device", stat.S_IFSOCK: "a socket"}


def input_limit(what: str) -> int:
    """The size limit (bytes) for input files of kind ``what``."""
    override = os.environ.get(LIMIT_VARIABLE, "").strip()
    if override:
        try:
            return int(float(override) * (1 << 20))
        except ValueError:
            pass
    return MAX_INPUT_BYTES.get(what, _DEFAULT_LIMIT)


def _size(n: int) -> str:
    return f"{n / (1 << 30):.1f} GiB" if n >= 1 << 30 else f"{n / (1 << 20):.1f} MiB"


#: O_NONBLOCK: opening a FIFO must not wait for a writer (it is refused after opening).
#: Windows has no such flag (nor FIFOs that block an open): there the file is looked at
#: (``stat``) before it is opened, then again (``fstat``) once it is. O_BINARY: no
#: newline translation on Windows. Descriptors are not inherited (PEP 446) everywhere.
_NONBLOCK = getattr(os, "O_NONBLOCK", 0)
_READ_FLAGS = os.O_RDONLY | _NONBLOCK | getattr(os, "O_BINARY", 0)


def _check_kind(st: os.stat_result, path: Path, error: type[Exception], what: str) -> None:
    """Refuse anything but a regular file (a folder, a FIFO, a device, a socket)."""
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{path}: is a folder, not a {what} file; give the path of the file")
    if not stat.S_ISREG(st.st_mode):
        kind = _KINDS.get(stat.S_IFMT(st.st_mode), "not a regular file")
        raise error(f"{path}: is {kind}, not a {what} file; deftransfer reads only regular "
                    "files: save the data to a file and give its path")


def open_input(path: Path, error: type[Exception], what: str, *,
               limited: bool = True) -> BinaryIO:
    """``path`` opened for reading (binary), checked to be a regular file within the size
    limit of its kind; a missing, unreadable, odd or oversized file raises ``error``.

    ``what`` is the kind of file expected ("mesh", "marker", ...), used in the message
    and for the size limit (:func:`input_limit`). ``limited=False`` is for files read a
    block at a time (point caches: :mod:`deftransfer.io.frames`), which no size can make
    take more memory, so they have no limit.
    """
    if not _NONBLOCK:  # Windows: what is no regular file is refused before opening it
        try:
            before = os.stat(path)
        except (OSError, ValueError):
            pass  # opening it says what is wrong
        else:
            _check_kind(before, path, error, what)
    try:
        fd = os.open(path, _READ_FLAGS)
    except FileNotFoundError as err:
        raise error(f"{path}: no such {what} file; check the path") from err
    except IsADirectoryError as err:
        raise error(f"{path}: is a folder, not a {what} file; give the path of the file") from err
    except OSError as err:
        raise error(
            f"{path}: cannot read ({err.strerror or err}); check the file's permissions"
        ) from err
    except ValueError as err:  # e.g. a NUL byte in a path that came from a config file
        raise error(f"{quoted(str(path))}: not a valid file path ({err})") from err
    try:
        st = os.fstat(fd)
        _check_kind(st, path, error, what)
        limit = input_limit(what)
        if limited and st.st_size > limit:
            raise error(_too_big(path, what, limit).replace(
                "is larger than", f"is {_size(st.st_size)}, more than"))
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def _too_big(path: Path, what: str, limit: int) -> str:
    return (f"{path}: is larger than the {_size(limit)} deftransfer reads from a {what} "
            f"file; if it is right, set {LIMIT_VARIABLE} to a larger size in MiB")


def read_bytes(path: Path, error: type[Exception], what: str) -> bytes:
    """The bytes of ``path``, opened by :func:`open_input` (which says what it raises)."""
    limit = input_limit(what)
    with open_input(path, error, what) as fh:
        size = os.fstat(fh.fileno()).st_size
        try:
            # read(n) allocates n bytes up front: ask for the size the file has, then
            # for the rest in pieces (a file that grows, or one that reports no size).
            chunks = [fh.read(size + 1)]
            total = len(chunks[0])
            while total > size and total <= limit:
                chunk = fh.read(min(1 << 20, limit + 1 - total))
                if not chunk:
                    break
                chunks.append(chunk)
                total += len(chunk)
        except OSError as err:
            raise error(f"{path}: cannot read ({err.strerror or err})") from err
        if total > limit:
            raise error(_too_big(path, what, limit))
    return chunks[0] if len(chunks) == 1 else b"".join(chunks)


def _clip(text: str) -> str:
    """A library's message about input, escaped and cut (it may quote the input)."""
    return printable(text[:QUOTE_LIMIT] + ("…" if len(text) > QUOTE_LIMIT else ""))


#: Most values (scalars and collections) a YAML file may stand for once its aliases
#: are expanded. A marker file of 10,000 pairs is 30,000; a "billion laughs" of ten
#: lines is a billion.
MAX_YAML_VALUES = 1_000_000
#: Deepest nesting of YAML collections accepted (deftransfer's files need four).
MAX_YAML_DEPTH = 100


class _TooLarge(Exception):
    def __init__(self, event: Any) -> None:
        super().__init__()
        self.event = event


def _expanded_size_checked(text: str, loader: Any) -> None:
    """Count the values the YAML stands for with every alias expanded (on the event
    stream, before anything is built) and raise :class:`_TooLarge` past the limit."""
    import yaml

    sizes: dict[str, int] = {}  # anchor -> size of the value it names
    stack: list[list] = [[None, 0]]
    for event in yaml.parse(text, Loader=loader):
        if isinstance(event, (yaml.SequenceStartEvent, yaml.MappingStartEvent)):
            stack.append([event.anchor, 1])
            if len(stack) > MAX_YAML_DEPTH:
                raise RecursionError
            continue
        if isinstance(event, yaml.ScalarEvent):
            size = 1
            if event.anchor:
                sizes[event.anchor] = 1
        elif isinstance(event, yaml.AliasEvent):
            size = sizes.get(event.anchor, 1)
        elif isinstance(event, (yaml.SequenceEndEvent, yaml.MappingEndEvent)):
            anchor, size = stack.pop()
            if anchor:
                sizes[anchor] = size
        else:
            continue
        stack[-1][1] += size
        if stack[-1][1] > MAX_YAML_VALUES:
            raise _TooLarge(event)


def _python_error(text: str) -> Exception | None:
    """The pure-Python parser's error for ``text`` (None if it parses)."""
    import yaml

    try:
        for _ in yaml.parse(text, Loader=yaml.SafeLoader):
            pass
    except yaml.YAMLError as err:
        return err
    return None


def _loader():
    import yaml

    return getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def yaml_value(text: str, path: Path, error: type[Exception]) -> Any:
    """The value of a YAML document; malformed YAML, or YAML whose aliases expand past
    :data:`MAX_YAML_VALUES` values, raises ``error`` naming the line.

    Without PyYAML (a stock Blender's Python) the document is read by
    :func:`deftransfer.io.yaml_subset.subset_yaml_value`, which reads the YAML of
    deftransfer's files to the same values and refuses the rest (anchors, tags, block
    scalars) naming the line; impossible values and deep nesting raise the same errors.
    """
    try:
        import yaml
    except ImportError:
        yaml = None
    try:
        if yaml is None:
            return _subset_value(text, path, error)
        return _pyyaml_value(yaml, text, path, error)
    except error:  # already the message (errors are ValueErrors too)
        raise
    except (ValueError, TypeError, OverflowError) as err:
        # PyYAML's constructors raise these for well-formed but impossible values
        # ("!!int 1.5", "2001-02-30", integers of more than 4300 digits).
        raise error(f"{path}: not valid YAML: {_clip(str(err))}; fix the value") from err
    except RecursionError as err:
        raise error(f"{path}: not valid YAML: nested too deeply") from err


def _not_valid(path: Path, line: int | None, problem: str) -> str:
    at = f" (line {line + 1})" if line is not None else ""
    return f"{path}: not valid YAML{at}: {_clip(problem)}"


def _subset_value(text: str, path: Path, error: type[Exception]) -> Any:
    from .yaml_subset import YamlSubsetError, subset_yaml_value

    try:
        return subset_yaml_value(text, MAX_YAML_DEPTH)
    except YamlSubsetError as err:
        raise error(_not_valid(path, err.line, err.problem)) from err


def _pyyaml_value(yaml: Any, text: str, path: Path, error: type[Exception]) -> Any:
    loader = _loader()
    try:
        _expanded_size_checked(text, loader)
        return yaml.load(text, Loader=loader)  # noqa: S506 - a safe loader
    except _TooLarge as big:
        mark = big.event.start_mark
        at = f" (line {mark.line + 1})" if mark is not None else ""
        raise error(
            f"{path}: the YAML stands for more than {MAX_YAML_VALUES:,} values once its "
            f"aliases (*name) are expanded{at}; write the values out instead of aliasing "
            "them over and over"
        ) from None
    except yaml.YAMLError as err:
        if loader is not yaml.SafeLoader:  # the pure-Python parser says more (which character)
            err = _python_error(text) or err
        mark = getattr(err, "problem_mark", None)
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        if "nesting depth" in problem:  # libyaml's limit; the Python parser recurses instead
            raise error(f"{path}: not valid YAML: nested too deeply") from err
        raise error(_not_valid(path, None if mark is None else mark.line, problem)) from err


def file_sha256(path: Path, error: type[Exception], what: str) -> str:
    """The SHA-256 of the file ``path`` (hex), read a block at a time (any size).

    Raises
    ------
    ``error``
        The file cannot be read.
    """
    digest = hashlib.sha256()
    with open_input(path, error, what, limited=False) as fh:
        try:
            while block := fh.read(1 << 22):
                digest.update(block)
        except OSError as err:
            raise error(f"{path}: cannot read ({err.strerror or err})") from err
    return digest.hexdigest()


def reread_unchanged(path: str | os.PathLike, read: Callable[[str | os.PathLike], Any], *,
                     V: np.ndarray, F: np.ndarray, sha256: str, what: str,
                     error: type[Exception]) -> Any:
    """``read(path)``, the mesh of a file read before (``V``, ``F`` and the file's
    ``sha256`` from then), if the file is unchanged: the same bytes, and the same arrays
    read again; else None."""
    if file_sha256(Path(path), error, what) != sha256:
        return None
    mesh = read(path)
    same = mesh.V.shape == np.shape(V) and np.array_equal(mesh.F, F)
    return mesh if same and np.array_equal(mesh.V, V) else None

"""OBJ results out: new positions (and normals) written into the target file's own
lines (:class:`~.surface.ObjExtra`), a file per pose, streamed."""

from __future__ import annotations

import dataclasses
import os
import re
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from ...errors import printable
from ...geometry import recomputed_normals
from ...mesh import Mesh, PoseHeader, PoseSet
from ..sinks import Counter, NewFile, Sink, written_files
from .surface import ObjExtra

#: Significant digits written for coordinates, relative to the largest one in the file.
SIGNIFICANT_DIGITS = 9


def _format_rows(prefix: str, X: np.ndarray) -> list[bytes]:
    """``prefix x y z`` lines for the rows of X, as bytes.

    Fixed-point with ``SIGNIFICANT_DIGITS`` digits relative to the largest
    magnitude (so the precision follows the mesh's size, not its units), built
    digit by digit with numpy: five times faster than ``%``-formatting.
    """
    X = np.asarray(X, np.float64)
    if len(X) == 0:
        return []
    top = float(np.abs(X).max())
    int_digits = len(str(int(top))) if top >= 1 else 1
    decimals = max(SIGNIFICANT_DIGITS - (int(np.floor(np.log10(top))) + 1 if top > 0 else 0), 1)
    if int_digits + decimals > 17:  # beyond int64: astronomically large or tiny coordinates
        fmt = (prefix + " %.9g %.9g %.9g\n") * len(X)
        return (fmt % tuple(np.where(X == 0, 0.0, X).ravel().tolist())).encode().split(b"\n")[:-1]
    q = np.rint(np.abs(X) * 10.0**decimals).astype(np.int64)
    int_digits = max(int_digits, len(str(int(q.max() // 10**decimals))))
    # Each field: " ", a sign slot, the integer digits, ".", the decimals. Written
    # straight into the output buffer, least significant digit first, one scalar
    # division per digit (numpy's fast path); leading zeros become spaces and the
    # sign sits just left of the first digit.
    width = 3 + int_digits + decimals
    head = prefix.encode()
    line = np.full((len(X), len(head) + 3 * width + 1), ord(" "), np.uint8)
    line[:, : len(head)] = np.frombuffer(head, np.uint8)
    line[:, -1] = ord("\n")
    field = line[:, len(head) : -1].reshape(len(X), 3, width)
    negative = (X < 0) & (q > 0)
    placed = np.zeros(X.shape, bool)
    rest = q
    point = 2 + int_digits
    field[..., point] = ord(".")
    columns = [*range(width - 1, point, -1), *range(point - 1, 0, -1)]
    for i, col in enumerate(columns):
        quotient = rest // 10
        digit = (rest - quotient * 10).astype(np.uint8) + ord("0")
        if i <= decimals:  # decimals and the units digit are always written
            field[..., col] = digit
        else:
            done = rest == 0
            field[..., col] = np.where(
                done, np.where(negative & ~placed, ord("-"), ord(" ")), digit
            )
            placed |= done
        rest = quotient
    field[..., 1] = np.where(negative & ~placed, ord("-"), field[..., 1])
    return line.tobytes().split(b"\n")[:-1]


def obj_bytes(mesh: Mesh, V: np.ndarray, header: str = "") -> bytes:
    """The bytes of ``mesh``'s OBJ file with vertex positions ``V`` (and normals) replaced.

    Everything else (faces as written, ``vt``, materials, groups, comments, line
    endings) is kept. ``header`` lines are prepended as ``#`` comments.
    """
    V = np.asarray(V, np.float64)
    if V.shape != mesh.V.shape:
        raise ValueError(f"V has shape {V.shape}, the mesh has {mesh.V.shape}")
    layout = mesh.extra if isinstance(mesh.extra, ObjExtra) else None
    eol = b"\r\n" if layout is not None and layout.crlf else b"\n"
    head = b"".join(b"# " + h.encode() + eol for h in header.splitlines())
    if layout is None:
        faces = ("f %d %d %d\n" * len(mesh.F)) % tuple((mesh.F + 1).ravel().tolist())
        return head + b"\n".join(_format_rows("v", V)) + b"\n" + faces.encode()
    lines = layout.lines.copy()
    new_v = _format_rows("v", V)
    new_n = _format_rows("vn", recomputed_normals(mesh, V)) if mesh.n_normals else []
    if layout.crlf:
        new_v = [s + b"\r" for s in new_v]
        new_n = [s + b"\r" for s in new_n]
    lines[layout.v_lines] = new_v
    if new_n:
        lines[layout.vn_lines] = new_n
    return head + b"\n".join(lines.tolist())


def with_materials_for(mesh: Mesh, out_dir: str | os.PathLike) -> Mesh:
    """``mesh`` with its ``mtllib`` lines naming the material files for OBJ files in ``out_dir``.

    A result keeps its target's ``mtllib x.mtl``, which names a file beside the
    target: written into another folder, it would find no ``x.mtl`` there (Blender
    then shows every material grey). So each relative material file that exists
    beside the target is named by its path relative to ``out_dir`` (absolute where
    there is none, e.g. on another drive). Nothing is copied: the ``.mtl`` names its
    textures relative to itself, so they are found too, no file is written beside
    the results (none of the user's can be overwritten), and edits to the
    materials show in every result. Lines naming a missing file are left as written.

    Returns
    -------
    Mesh
        ``mesh`` itself when nothing changes.
    """
    if not isinstance(mesh.extra, ObjExtra) or mesh.path is None:
        return mesh
    base = Path(os.path.abspath(mesh.path)).parent
    out = Path(os.path.abspath(out_dir))

    def linked(name: str) -> str:
        original = base / name
        if Path(name).is_absolute() or not original.is_file():
            return name
        try:
            return Path(os.path.relpath(original, out)).as_posix()
        except ValueError:  # another drive: no relative path
            return original.as_posix()

    return with_mtllib_renamed(mesh, linked)


def with_mtllib_renamed(mesh: Mesh, rename: Callable[[str], str]) -> Mesh:
    """``mesh`` with every material library its ``mtllib`` lines name, ``name``, named
    ``rename(name)`` instead (the line's ending kept). A line whose whole rest names a
    file beside the mesh is one name with spaces (``mtllib my materials.mtl``).

    Returns
    -------
    Mesh
        ``mesh`` itself when nothing changes (or it has no OBJ lines).
    """
    layout = mesh.extra
    if not isinstance(layout, ObjExtra):
        return mesh
    base = Path(os.path.abspath(mesh.path)).parent if mesh.path is not None else None
    lines = layout.lines
    starts = np.char.startswith(lines.astype(bytes), b"mtllib")
    changed = None
    for i in np.flatnonzero(starts):
        line = lines[i]
        cr = line.endswith(b"\r")
        words = line.rstrip(b"\r").split()
        if words[0] != b"mtllib" or len(words) < 2:
            continue
        whole = line.rstrip(b"\r").split(maxsplit=1)[1].strip()
        if base is not None and (base / whole.decode("utf-8", errors="surrogateescape")).is_file():
            words = [b"mtllib", whole]  # one name with spaces (mtllib my materials.mtl)
        names = [rename(word.decode("utf-8", errors="surrogateescape")) for word in words[1:]]
        new = ("mtllib " + " ".join(names)).encode("utf-8", errors="surrogateescape")
        new += b"\r" if cr else b""
        if new != line:
            if changed is None:
                changed = lines.copy()
            changed[i] = new
    if changed is None:
        return mesh
    return dataclasses.replace(mesh, extra=dataclasses.replace(layout, lines=changed))


def _in_threads(fn, items):
    """``map(fn, items)`` on up to two threads, in order (numpy releases the GIL in
    most of the formatting: 10 camel OBJs take 0.19 s instead of 0.28 s)."""
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(max_workers=min(2, os.cpu_count() or 1))
    try:
        yield from pool.map(fn, items)
    finally:  # stopped early (an error, a signal): drop the items not started
        pool.shutdown(wait=True, cancel_futures=True)


#: The first comment line of a result OBJ: "deftransfer <version>: <target> in the pose of ...".
_RESULT_LINE = re.compile(rb"#\s*deftransfer [^:\n]*: (.+) in the pose of ")
_TARGET_LINE = re.compile(rb"#\s*target: (.+)")


def result_header(*, target: Path | None, pose: str, correspondence: str, version: str) -> str:
    """The header comment of a result OBJ: what made it, from which target and pose.

    :func:`result_target` reads it back, so a later run knows the file is a result
    it may replace.
    """
    # Names are escaped: a newline in a file name must not end the comment.
    name = printable(target.name) if target else "target"
    lines = [f"deftransfer {version}: {name} in the pose of {printable(pose)}",
             f"correspondence: {printable(correspondence)}; only vertex positions (and "
             "normals) differ from the target file"]
    if target is not None:
        lines.append(f"target: {printable(os.path.abspath(target))}")
    return "\n".join(lines)


def result_target(path: str | os.PathLike) -> str | None:
    """The target named by a result OBJ's header (its absolute path, or for results of
    older versions its file name, as :func:`~deftransfer.errors.printable` shows it);
    None if the file is not a result of deftransfer."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError:
        return None
    lines = head.replace(b"\r", b"").split(b"\n")[:4]
    first = _RESULT_LINE.match(lines[0]) if lines else None
    if first is None:
        return None
    for line in lines[1:]:
        found = _TARGET_LINE.fullmatch(line)
        if found:
            return found.group(1).decode("utf-8", "replace")
    return first.group(1).decode("utf-8", "replace")


class _ObjSink:
    """OBJ results written as they come: a file per pose (formatted on two threads)."""

    def __init__(self, new_file: NewFile, header: PoseHeader) -> None:
        self.new_file, self.mesh = new_file, header.mesh
        self.count = Counter(header)
        self.written: list[tuple[str, int]] = []

    def write(self, V: np.ndarray, names: tuple[str, ...], comments: tuple[str, ...]) -> None:
        self.count.add(V)
        texts = _in_threads(lambda item: obj_bytes(self.mesh, item[0], item[1]),
                            zip(V, comments, strict=True))
        for name, text in zip(names, texts, strict=True):
            with self.new_file(f"{name}.obj") as fh:
                fh.write(text)
            self.written.append((f"{name}.obj", len(text)))

    def close(self) -> list[tuple[str, int]]:
        self.count.check()
        return self.written

    def abort(self) -> None:
        """Nothing is open between chunks."""


def obj_sink(new_file: NewFile, header: PoseHeader) -> Sink:
    """The streaming writer of the ``obj`` format (:mod:`deftransfer.io.sinks`):
    ``<pose name>.obj`` for every pose, in the layout of the posed mesh's file, each
    with its comment as the header."""
    return _ObjSink(new_file, header)


def obj_files(poses: PoseSet) -> Iterator[tuple[str, bytes]]:
    """``<name>.obj`` for every pose, in the layout of the posed mesh's file."""
    return written_files(obj_sink, poses)

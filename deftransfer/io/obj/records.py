"""An OBJ file's records: its text as lines (encodings, continued lines), the lines of
each statement, and their numbers and face corners parsed with numpy over the bytes."""

from __future__ import annotations

import dataclasses
import hashlib
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ...errors import MeshError, quoted
from ..input_files import read_bytes

_WS = (ord(" "), ord("\t"), ord("\r"), ord("\v"), ord("\f"))


@dataclasses.dataclass(frozen=True)
class ObjLines:
    """An OBJ file split into lines, with the line numbers of each record kind."""

    path: Path
    lines: np.ndarray  # object array of bytes, one per line (without "\n")
    kind: np.ndarray  # 1 v, 2 vn, 3 f, 4 o, 5 g, 6 usemtl, 0 anything else
    cr: bool
    sha256: str

    def numbers(self, k: int) -> np.ndarray:
        return np.flatnonzero(self.kind == k)

    def records(self, k: int) -> list[bytes]:
        return self.lines[self.kind == k].tolist()


def keyword_lines(data: bytes, keyword: bytes) -> np.ndarray:
    """Which lines of ``data`` start with ``keyword`` and a blank: a (lines,) bool array.

    From the first bytes of every line, without a Python loop over the lines.
    """
    buf = np.frombuffer(data, np.uint8)
    starts = np.r_[0, np.flatnonzero(buf == 10) + 1]
    padded = np.r_[buf, np.zeros(len(keyword) + 1, np.uint8)]
    hit = np.ones(len(starts), bool)
    for i, byte in enumerate(keyword):
        hit &= padded[starts + i] == byte
    after = padded[starts + len(keyword)]
    return hit & ((after == 32) | (after == 9))


def _text(data: bytes, path: Path) -> bytes:
    """The file's text as UTF-8 bytes, one record a line: a UTF-8 byte-order mark
    dropped, UTF-16 text (with a byte-order mark, or little-endian ASCII without one)
    re-encoded, and continued lines (a ``\\`` at the end) joined."""
    if data[:3] == b"\xef\xbb\xbf":
        data = data[3:]
    elif data[:2] in (b"\xff\xfe", b"\xfe\xff") or (
            len(data) > 1 and not data[1:4096:2].strip(b"\0") and data[0:4096:2].strip(b"\0")):
        try:
            data = data.decode("utf-16" if data[:2] in (b"\xff\xfe", b"\xfe\xff")
                               else "utf-16-le").encode("utf-8")
        except UnicodeDecodeError as err:
            raise MeshError(f"{path}: looks like UTF-16 text but does not decode ({err}); save "
                            "it as UTF-8") from err
    if data.find(b"\\") >= 0:  # one byte: as fast as memchr, the pair is 8x slower
        data = re.sub(rb"\\[ \t]*\r?\n", b" ", data)
    return data


def split_obj(path: Path, data: bytes | None = None) -> ObjLines:
    """The lines of the OBJ file ``path`` (or of its bytes ``data``, already read)."""
    raw = read_bytes(path, MeshError, "mesh") if data is None else data
    data = _text(raw, path)
    if not data.strip():
        raise MeshError(f"{path}: the file is empty; an OBJ mesh needs 'v' and 'f' lines")
    if b"\0" in data[:65536]:
        raise MeshError(
            f"{path}: is a binary file, not a text OBJ mesh; export the mesh as OBJ"
        )
    lines = np.array(data.split(b"\n"), dtype=object)
    kind = np.zeros(len(lines), np.int8)
    for k, keyword in ((1, b"v"), (2, b"vn"), (3, b"f"), (4, b"o"), (5, b"g"), (6, b"usemtl")):
        kind[keyword_lines(data, keyword)] = k
    return ObjLines(path, lines, kind, cr=b"\r\n" in data[:65536],
                     sha256=hashlib.sha256(raw).hexdigest())


def _uncommented(records: list[bytes], joined: bytes) -> tuple[list[bytes], bytes]:
    """Records without their inline comments (``f 1 2 3 # a note``), and their ``joined``
    bytes again (the records as they are when none has one)."""
    if joined.find(b"#") < 0:
        return records, joined
    records = [r.split(b"#", 1)[0] if b"#" in r else r for r in records]
    return records, None


def record_floats(records: list[bytes], path: Path, what: str, lines: np.ndarray) -> np.ndarray:
    """The three numbers after the keyword of every record -> (k, 3) array."""
    if not records:
        return np.zeros((0, 3))
    records, joined = _uncommented(records, b" ".join(records))
    tokens = (joined if joined is not None else b" ".join(records)).split()
    X = None
    try:
        if len(tokens) == 4 * len(records):
            X = np.array(tokens, dtype=object).reshape(-1, 4)[:, 1:].astype(np.float64)
        else:  # extra fields (v x y z w, vertex colours): take the first three
            rows = [r.split()[1:4] for r in records]
            if all(len(r) == 3 for r in rows):
                X = np.array(rows, dtype=np.float64)
    except ValueError:
        X = None
    if X is None:
        for i, r in enumerate(records):
            parts = r.split()[1:4]
            try:
                ok = len(parts) == 3 and all(isinstance(float(p), float) for p in parts)
            except ValueError:
                ok = False
            if not ok:
                raise MeshError(
                    f"{path}: line {lines[i] + 1}: a {what} needs three numbers, "
                    f"found {quoted(r.decode(errors='replace').strip())}"
                )
        raise MeshError(f"{path}: malformed {what} records")  # pragma: no cover
    refuse_first(~np.isfinite(X).all(axis=1), path, lines, lambda i: (
        f"a {what} coordinate is not finite "
        f"({quoted(records[i].decode(errors='replace').strip())}); fix or remove it"))
    return X


def corner_indices(
    records: list[bytes], path: Path, lines: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Corner count per face, and per corner the raw v, vn and vt index (0 = none)."""
    records, joined = _uncommented(records, b"\n".join(r[2:] for r in records))
    if joined is None:
        joined = b"\n".join(r[2:] for r in records)
    buf = np.frombuffer(joined, np.uint8)
    newline = buf == 10
    sep = np.isin(buf, _WS) | newline
    token_start = ~sep & np.r_[True, sep[:-1]]
    sizes = np.bincount(np.cumsum(newline)[token_start], minlength=len(records))
    if (sizes < 3).any():
        i = int(np.flatnonzero(sizes < 3)[0])
        raise MeshError(
            f"{path}: line {lines[i] + 1}: a face needs at least 3 vertices, found "
            f"{int(sizes[i])} ({quoted(records[i].decode(errors='replace').strip())})"
        )
    n_corners = int(sizes.sum())
    try:
        if b"/" not in joined:
            v = np.array(joined.split(), dtype=np.int64)
            none = np.zeros(n_corners, np.int64)
            return sizes, v, none, none
        # "a//c" -> "a/0/c" so every corner has the same field count; 0 is no valid index.
        fields = joined.replace(b"//", b"/0/").replace(b"/", b" ").split()
        width, rest = divmod(len(fields), n_corners)
        if rest == 0 and width in (2, 3) and _uniform(buf, token_start, n_corners, width):
            table = np.array(fields, dtype=np.int64).reshape(n_corners, width)
            vn = table[:, 2] if width == 3 else np.zeros(n_corners, np.int64)
            return sizes, table[:, 0], vn, table[:, 1]
    except (ValueError, OverflowError):  # malformed or huge: the slow path says where
        pass
    return (sizes, *_corner_indices_slow(records, path, lines))


def _uniform(buf: np.ndarray, token_start: np.ndarray, n_corners: int, width: int) -> bool:
    """True if every face corner has ``width - 1`` slashes (one form: ``v/vt``, or
    ``v/vt/vn`` and ``v//vn``): a file mixing forms (``1//1 2//2 3 4``) may have the
    right total and still need the per-corner parse."""
    slash = buf == ord("/")
    if int(slash.sum()) != (width - 1) * n_corners:
        return False
    per_corner = np.bincount(np.cumsum(token_start)[slash] - 1, minlength=n_corners)
    return bool((per_corner == width - 1).all())


#: Larger OBJ indices cannot be valid (and would overflow int64 arithmetic).
_MAX_OBJ_INDEX = 2**62


def _corner_indices_slow(
    records: list[bytes], path: Path, lines: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-token parse for faces that mix ``v``, ``v/vt``, ``v//vn`` forms or are malformed."""
    v: list[int] = []
    vn: list[int] = []
    vt: list[int] = []
    for i, rec in enumerate(records):
        for tok in rec.split()[1:]:
            parts = tok.split(b"/")
            try:
                if len(parts) > 3:
                    raise ValueError
                v.append(int(parts[0]))
                vn.append(int(parts[2]) if len(parts) > 2 and parts[2] else 0)
                vt.append(int(parts[1]) if len(parts) > 1 and parts[1] else 0)
            except ValueError:
                raise MeshError(
                    f"{path}: line {lines[i] + 1}: malformed face corner "
                    f"{quoted(tok.decode(errors='replace'))} (expected v, v/vt, v//vn or v/vt/vn)"
                ) from None
            if max(abs(v[-1]), abs(vn[-1])) > _MAX_OBJ_INDEX:
                raise MeshError(
                    f"{path}: line {lines[i] + 1}: face corner {quoted(tok)} "
                    "has an index out of range (far more than the file's records; OBJ indices "
                    "start at 1)"
                )
    return np.array(v, np.int64), np.array(vn, np.int64), np.array(vt, np.int64)


def refuse_first(bad: np.ndarray, path: Path, line: np.ndarray,
                 problem: Callable[[int], str]) -> None:
    """Raise :class:`MeshError` at the first record ``bad`` marks: its file line (``line``
    of it, 0-based) and ``problem(i)``, what is wrong with record ``i``."""
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise MeshError(f"{path}: line {line[i] + 1}: {problem(i)}")


def resolve(
    raw: np.ndarray, defined_before: np.ndarray, total: int, path: Path, what: str,
    corner_line: np.ndarray,
) -> np.ndarray:
    """OBJ indices (1-based, negative = relative to what is defined so far) -> 0-based."""
    idx = np.where(raw < 0, defined_before + raw, raw - 1)
    refuse_first((raw == 0) | (idx < 0) | (idx >= total), path, corner_line, lambda i: (
        f"{what} index {int(raw[i])} is out of range "
        f"(the file has {total} {what} records; OBJ indices start at 1)"))
    return idx

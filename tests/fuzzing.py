"""What the property-based and fuzz tests of the file readers share (a plain module,
imported as such): hypothesis's fixed, bounded settings, the mutations of a valid file,
and the check that a reader raises the project's own errors only."""

from __future__ import annotations

from pathlib import Path

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from deftransfer.errors import DeftransferError

# Fixed, bounded runs: the same examples every time, the whole file in a few seconds.
# Half the examples of 120 / 250 reach the same lines and branches of deftransfer.io but
# four that the readers' own tables pin (an empty and a binary OBJ, impossible YAML values).
FAST = settings(
    derandomize=True,
    deadline=None,
    max_examples=60,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    database=None,
)
FUZZ = settings(FAST, max_examples=125)


def write(folder: Path, name: str, data: bytes | str) -> Path:
    path = folder / name
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return path


#: A marker file as text, seed of the marker and config readers' fuzz tests.
MARKERS_TXT = "# source target\n0 1  # nose\n2 3\n\n4, 5\n"

JUNK_TOKENS = [
    b"nan", b"-inf", b"1e999", b"-0", b"0", b"-99999999999999999999999", b"1" * 5000, b"//",
    b"/", b"///", b"f", b"v", b"vn", b"vt", b"\0", b"\xff\xfe", b"\xe2\x82", b"#", b"\t",
    b"\r", b"\n", b" ", b":", b",", b"[", b"]", b"{", b"}", b"- ", b"!!python/object:os.system",
    b"!!int 1.5", b"!!binary x", b"&a [*a]", b"*x", b"? [1]\n: 2", b"2001-02-30", b"markers:",
    b"source:", b"reference:", b"\"", b"'", b"%YAML 1.1", b"---", b"...", b"<<: 1",
    b"[" * 3000, b"1/2/3/4", b"1.5", b"0x10", b"\xc3\xa9", b"99999999999999999999999",
    b'"\\0"', b'"\\x00"', b"~nosuchuser/", b".inf", b".nan", b"m.txt", b"/",
]


@st.composite
def mutated(draw, seed: bytes):
    """``seed`` after a few random edits (or entirely random bytes)."""
    if draw(st.integers(0, 9)) == 0:
        return draw(st.binary(max_size=300))
    data = seed
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "truncate", "delete", "duplicate", "insert", "swap"]))
        lines = data.split(b"\n")
        if op == "flip" and data:
            i = draw(st.integers(0, len(data) - 1))
            data = data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1 :]
        elif op == "truncate":
            data = data[: draw(st.integers(0, len(data)))]
        elif op == "delete" and lines:
            i = draw(st.integers(0, len(lines) - 1))
            data = b"\n".join(lines[:i] + lines[i + 1 :])
        elif op == "duplicate" and lines:
            i = draw(st.integers(0, len(lines) - 1))
            data = b"\n".join(lines[: i + 1] + lines[i:])
        elif op == "insert":
            i = draw(st.integers(0, len(data)))
            data = data[:i] + draw(st.sampled_from(JUNK_TOKENS)) + data[i:]
        elif op == "swap" and len(lines) > 1:
            i = draw(st.integers(0, len(lines) - 2))
            lines[i], lines[i + 1] = lines[i + 1], lines[i]
            data = b"\n".join(lines)
    return data


def only_own_errors(read, path: Path) -> None:
    try:
        read(path)
    except DeftransferError as err:
        message = str(err)
        assert message and "\n" not in message, message  # the CLI prints it on one line
        assert path.parent.name in message, message  # it names the file

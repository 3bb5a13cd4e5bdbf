"""What a result may replace: never a run's input (by identity, so links count), and an
existing file only if it is a previous result of this tool, for the same target where
the format says which (the rules :class:`~deftransfer.output.commit.Staging` applies to
every file it stages)."""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import DeftransferError, OutputError, printable
from ..io.correspondence_file import correspondence_target
from ..io.obj import result_target

if TYPE_CHECKING:
    from ..mesh import Mesh

#: How much of an existing file :func:`previous_result` reads.
_HEAD_BYTES = 64 * 1024
_SIGNATURE = b"deftransfer"

#: ``replaces(path)``: may the existing file at ``path`` be replaced by this run?
Replaces = Callable[[Path], bool]


def previous_result(path: Path) -> bool:
    """True if the file at ``path`` was written by this tool (it says so near its start)."""
    try:
        with open(path, "rb") as fh:
            return _SIGNATURE in fh.read(_HEAD_BYTES)
    except OSError:
        return False


def file_identity(st: os.stat_result) -> tuple[int, int]:
    """A file's identity, whatever its path: (device, inode)."""
    return st.st_dev, st.st_ino


def check_replaceable(
    path: Path, *, inputs: dict[tuple[int, int], tuple[str, Path]], replaces: Replaces | None
) -> None:
    """Raise :class:`OutputError` unless writing ``path`` destroys nothing of the user's.

    ``inputs`` maps (device, inode) to (role, path) of the run's input files.
    """
    try:
        st = os.stat(path)
    except (FileNotFoundError, NotADirectoryError):  # a new file (or its folder cannot be)
        if os.path.islink(path):
            raise OutputError(
                f"{path}: is a symbolic link to a missing file, not a result of deftransfer; "
                "move it away or choose another output folder", parameter="out_dir") from None
        return
    except OSError as err:
        raise OutputError(f"{path}: cannot check this file ({err.strerror or err})",
                          parameter="out_dir") from err
    hit = inputs.get(file_identity(st))
    if hit is not None:
        role, source = hit
        same = "" if Path(os.path.abspath(source)) == Path(os.path.abspath(path)) else (
            " (the same file)")
        raise OutputError(
            f"{path}: is the input {role} {source}{same}; writing the result there would "
            "replace it: choose another output folder", parameter="out_dir")
    if not stat.S_ISREG(st.st_mode):
        raise OutputError(f"{path}: exists and is not a regular file; move it away or choose "
                          "another output folder", parameter="out_dir")
    if not (replaces or previous_result)(path):
        raise OutputError(
            f"{path}: exists and is not a result of deftransfer for this target; move it "
            "away or choose another output folder", parameter="out_dir")


# What a result may replace: a previous result of this tool for the same target
# (check_replaceable refuses inputs and everything else).


def result_for(target_path: Path | None) -> Replaces:
    """``replaces`` for result OBJs: the header names the same target."""

    def replaces(path: Path) -> bool:
        named = result_target(path)
        if named is None:
            return False
        if target_path is None:
            return True
        if os.path.isabs(named):  # "/…" here, "C:\\…" on Windows
            return named == printable(os.path.abspath(target_path))
        return named == printable(Path(target_path).name)  # written by an older version

    return replaces


def correspondence_for(target_path: Path | None) -> Replaces:
    """``replaces`` for correspondence files: one made for the same target (or a damaged
    one of this tool, whose target cannot be read)."""
    want = os.path.abspath(target_path) if target_path else ""

    def replaces(path: Path) -> bool:
        recorded = correspondence_target(path)
        return previous_result(path) if recorded is None else recorded == want

    return replaces


def format_result_for(fmt, target: Mesh, obj_replaces: Replaces) -> Replaces | None:
    """``replaces`` for the files of result format ``fmt`` (a :class:`~deftransfer.io.Format`):
    OBJs by their header; a one-file format if its own reader reads it as poses of this
    target."""
    if fmt.name == "obj":
        return obj_replaces
    if fmt.read is None:
        return None  # the staging layer's default: the file says "deftransfer"

    def replaces(path: Path) -> bool:
        try:
            fmt.read(path, target)
        except DeftransferError:
            return False
        return True

    return replaces

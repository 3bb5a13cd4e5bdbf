"""The record a batch commits beside each result it finishes: what made it, what it is.

``OUT/<target>/<clip>.batch.json`` (and ``correspondence.batch.json`` for the
target's correspondence) is JSON: the job that made the result (its input files
and settings), the result's files with their sizes, and its number of frames. It
is committed (:mod:`deftransfer.io.commit`) in the result's own commit, renamed
into place after every file of it, so a record means a finished result: a run
stopped at any point leaves no record for what it did not finish, or the record of
the earlier, finished result (and a commit that dies half done is finished, record
last, by the next command on the folder). ``deftransfer batch`` skips a result whose record names
the same job and whose files are still there, with the recorded sizes, when no
input is newer than the record.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .. import __version__

#: The record of ``name``'s result in a target's folder is ``<name>`` + this.
RECORD_SUFFIX = ".batch.json"
_KIND = "deftransfer batch record"


def record_path(folder: str | os.PathLike, name: str) -> Path:
    """Where the record of the result ``name`` (a clip, or "correspondence") lives."""
    return Path(folder) / f"{name}{RECORD_SUFFIX}"


def comparable(job: Mapping[str, Any]) -> dict[str, Any]:
    """``job`` as a record holds it once read back (tuples as lists, paths as text), so
    that a job and a record's can be compared with ``==``."""
    return json.loads(json.dumps(job, default=str))


def batch_record_bytes(*, job: Mapping[str, Any], files: Mapping[str, int],
                       frames: int) -> bytes:
    """The record of a finished result: ``job`` (JSON-able), ``files`` (name relative to
    the record's folder -> size in bytes) and its number of ``frames``."""
    record = {"kind": _KIND, "version": __version__, "job": comparable(job),
              "files": dict(files), "frames": int(frames)}
    # "kind" first: it says "deftransfer" near the start, so a rerun may replace it
    return (json.dumps(record, indent=1) + "\n").encode()


def read_batch_record(path: str | os.PathLike) -> dict[str, Any] | None:
    """The record at ``path``, or None if there is none or it is not one (damaged,
    another file): then the result counts as not done."""
    try:
        record = json.loads(Path(path).read_bytes())
    except (OSError, ValueError):
        return None
    if (not isinstance(record, dict) or record.get("kind") != _KIND
            or not isinstance(record.get("job"), dict)
            or not isinstance(record.get("files"), dict)):
        return None
    return record

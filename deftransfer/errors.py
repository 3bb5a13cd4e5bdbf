"""Error types. Every error a user can cause is a :class:`DeftransferError`.

Each kind is also a :class:`ValueError`, so callers that only know the standard
library still catch them. The CLI prints ``deftransfer: error: <message>`` for
these and nothing else; any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations


class DeftransferError(ValueError):
    """Base class of all errors caused by input (files, arguments, settings).

    ``parameter`` names the library argument that the user can change to fix the
    problem (e.g. ``"out_dir"``); the message itself never names a command-line
    flag, the CLI adds its own (``--out``) from this.
    """

    def __init__(self, *args: object, parameter: str | None = None) -> None:
        super().__init__(*args)
        self.parameter = parameter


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
    """Something the user should know; the result is still written (e.g. a pose scale mismatch)."""

"""What the marker checks find: a :class:`Finding` each, of a kind in :data:`KINDS`, and
the error ``--strict`` makes of them."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from ..errors import MarkerError

if TYPE_CHECKING:
    pass


#: Warnings, by the mistake they name.
KINDS = ("one-based", "swapped", "duplicate-target", "few-markers", "left-right", "outlier",
         "unmatched", "far")


#: Notes: information, not a mistake (``--strict`` does not fail on them). "unchecked":
#: too few pairs to compare the markers with their 1-based or swapped reading.
NOTES = ("unchecked",)


@dataclasses.dataclass(frozen=True)
class Finding:
    """One warning: which mistake (one of :data:`KINDS`) and a one-line message; or a note
    (one of :data:`NOTES`)."""

    kind: str
    message: str

    @property
    def note(self) -> bool:
        """Whether this is information (a note), not a warning about a mistake."""
        return self.kind in NOTES


def out_of_range_hint(markers: np.ndarray, *, n_source: int, n_target: int) -> str:
    """What out-of-range markers look like they are: swapped columns or 1-based indices
    (when read that way every index is in range), or ``""``.

    Examples
    --------
    >>> out_of_range_hint(np.array([[3, 12], [0, 2]]), n_source=5, n_target=10)
    ''
    >>> out_of_range_hint(np.array([[9, 3], [1, 2]]), n_source=5, n_target=10)
    'the columns look swapped: read as target:source every index is in range (a marker file gives the source vertex first)'
    """  # noqa: E501
    M = np.asarray(markers)
    if M.ndim != 2 or M.shape[1] != 2 or M.dtype.kind not in "iu" or not M.size:
        return ""
    M = M.astype(np.int64)
    if M.min() >= 0 and M[:, 1].max() < n_source and M[:, 0].max() < n_target:
        return ("the columns look swapped: read as target:source every index is in range "
                "(a marker file gives the source vertex first)")
    if M.min() >= 1 and M[:, 0].max() <= n_source and M[:, 1].max() <= n_target:
        return ("the indices look 1-based: with 1 subtracted every index is in range "
                "(deftransfer counts vertices from 0)")
    return ""


def strict_error(findings: list[Finding], where: str) -> MarkerError:
    """The error ``--strict`` raises for warnings (each printed as a warning first)."""
    kinds = ", ".join(dict.fromkeys(f.kind for f in findings))
    return MarkerError(
        f"{where}: {len(findings)} marker warning{'s' if len(findings) > 1 else ''} ({kinds}) "
        "and --strict: nothing written; fix the markers, or run without --strict"
    )

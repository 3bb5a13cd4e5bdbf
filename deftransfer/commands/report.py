"""What every command reports, and the notes they share."""

from __future__ import annotations

import contextlib
import dataclasses
import platform
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

from .. import diagnostics, linalg
from ..errors import DeftransferWarning
from ..output.commit import finish_interrupted_commits
from ..settings import SLOW_FACTORISATION_SECONDS


@dataclasses.dataclass
class Report:
    """What a command did: files written, counts and timings (seconds)."""

    out_dir: Path
    files: list[Path] = dataclasses.field(default_factory=list)
    timings: dict[str, float] = dataclasses.field(default_factory=dict)
    counts: dict[str, float | str] = dataclasses.field(default_factory=dict)
    index: Path | None = None
    #: What the user should know that is no warning (``--strict`` passes): one line each.
    notes: list[str] = dataclasses.field(default_factory=list)
    #: How far the results are from reference results (``target.poses`` of a config).
    comparison: dict = dataclasses.field(default_factory=dict)


@contextlib.contextmanager
def timed(report: Report, step: str) -> Iterator[None]:
    """Add the seconds the block takes to ``report.timings[step]`` (a step timed in
    parts, such as the checks before and after the correspondence, adds up)."""
    t0 = time.perf_counter()
    yield
    report.timings[step] = report.timings.get(step, 0.0) + time.perf_counter() - t0


def finish_interrupted(*folders: Path) -> list[str]:
    """Before a command reads or writes its output folders: finish the commit a killed
    run left half done in each (:func:`~deftransfer.output.commit.finish_interrupted_commits`);
    returns a note per folder where there was one. A folder given twice is looked at once."""
    notes = []
    for folder in dict.fromkeys(Path(f) for f in folders):
        done = finish_interrupted_commits(folder)
        if done:
            notes.append(f"{folder}: finished putting in place {len(done)} files of an "
                         "earlier run that was stopped while it wrote them")
    return notes


FAST_HINT = 'pip install "deftransfer[fast]"'


_PARDISO_HINT = 'pip install "deftransfer[pardiso]"'


def slow_factorisation_notes(seconds: float, backend: str) -> list[str]:
    """The one line that says how to factorise faster: SuperLU took more than
    :data:`~deftransfer.settings.SLOW_FACTORISATION_SECONDS` and cvxopt is not installed.
    It names the ``pardiso`` extra too where MKL has wheels (x86-64 Linux and Windows) and
    it is missing."""
    if (backend not in ("splu", "splu-metis")
            or seconds <= SLOW_FACTORISATION_SECONDS
            or linalg.backend_available("cvxopt")):
        return []
    pardiso = ""
    if (platform.machine().lower() in ("x86_64", "amd64") and platform.system() != "Darwin"
            and not linalg.backend_available("pardiso")):
        pardiso = (f"; or {_PARDISO_HINT}, MKL's PARDISO, 4x faster to refactorise (not GPL: "
                   "Intel's licences)")
    return [f"the factorisation took {seconds:.1f} s with SciPy's SuperLU ({backend}); "
            f"{FAST_HINT} adds cvxopt's CHOLMOD, 4-5x faster on large meshes (cvxopt is "
            f"GPL-3 licensed){pardiso} (README, Licenses and data)"]


def warn_findings(findings: list[diagnostics.Finding], strict: bool, where: str) -> list[str]:
    """Each finding that is a mistake as a DeftransferWarning, then, with ``strict``, an
    error; the notes (not mistakes: ``--strict`` passes) are returned, for ``Report.notes``."""
    problems = [f for f in findings if not f.note]
    for finding in problems:
        warnings.warn(finding.message, DeftransferWarning, stacklevel=3)
    if strict and problems:
        raise diagnostics.strict_error(problems, where)
    return [f.message for f in findings if f.note]

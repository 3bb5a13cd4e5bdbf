"""``deftransfer view``: the results page of a folder."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import ConfigError
from .report import Report, finish_interrupted


def run_view(out_dir: str | os.PathLike) -> Report:
    """``deftransfer view``: the results page of ``out_dir`` (``report.index``), after
    finishing what a run stopped during its commit left there.

    Raises
    ------
    ConfigError
        The folder has no ``index.html``.
    """
    report = Report(out_dir=Path(out_dir))
    report.notes += finish_interrupted(report.out_dir)
    index = report.out_dir.resolve() / "index.html"
    if not index.is_file():
        raise ConfigError(
            f"{index}: no results page here; run deftransfer transfer (or run) with --out "
            f"{out_dir} first"
        )
    report.index = index
    return report

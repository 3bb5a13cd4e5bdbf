"""``deftransfer demo``: the bundled demo, a config run like any other."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import ConfigError
from ..settings import Given
from .report import Report
from .run import run_config

#: The bundled demo (models, walk and config), shipped inside the package.
DEMO_CONFIG = Path(__file__).resolve().parent.parent / "demo" / "demo.yaml"


def run_demo(*, out_dir: str | os.PathLike, given: Given | None = None, quiet: bool = True
             ) -> tuple[Report, Report, dict]:
    """Run the bundled demo's config (:data:`DEMO_CONFIG`) into ``out_dir``, as
    :func:`~deftransfer.commands.run.run_config` does.

    Raises
    ------
    ConfigError
        The demo's files are missing from this installation.
    """
    if not DEMO_CONFIG.is_file():
        raise ConfigError(
            f"{DEMO_CONFIG}: the demo files are missing from this installation of deftransfer; "
            "reinstall it (pip install --force-reinstall deftransfer)"
        )
    return run_config(DEMO_CONFIG, out_dir=out_dir, given=given, quiet=quiet)

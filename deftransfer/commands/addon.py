"""``deftransfer blender``: the Blender add-on's zip."""

from __future__ import annotations

import os
from pathlib import Path

from ..output import Staging
from .report import Report, finish_interrupted


def run_blender_addon(out_dir: str | os.PathLike) -> Report:
    """``deftransfer blender``: write ``out_dir/deftransfer_blender.zip``, the add-on to
    install in Blender (Edit > Preferences > Add-ons > Install from Disk). It replaces
    only an add-on zip this command wrote."""
    from ..blender.packaging import ZIP_NAME, addon_zip_bytes, is_addon_zip

    out_dir = Path(out_dir)
    report = Report(out_dir=out_dir)
    report.notes += finish_interrupted(out_dir)
    with Staging() as stage:
        stage.add(out_dir / ZIP_NAME, addon_zip_bytes(), replaces=is_addon_zip)
        report.files = stage.commit()
    return report

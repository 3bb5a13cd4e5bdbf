"""The add-on's engine box, in its panel and its preferences: which engine computes, or
what is missing and the button that fixes it (Install SciPy), an install's progress and
its result. Drawn into a layout it is given, so it imports no bpy at import time."""

from __future__ import annotations

import textwrap

from . import engine, install


def _wrapped(layout, context, text: str, icon: str = "NONE") -> None:
    """``text`` as labels of the width of the region (Blender's labels do not wrap)."""
    region = context.region
    scale = context.preferences.system.ui_scale if context.preferences else 1.0
    # About 7.6 pixels a character at scale 1 (Blender's interface font), less the icon's.
    width = max(20, int(((region.width if region else 600) - 50 * scale) / (7.6 * scale)))
    lines = textwrap.wrap(text, width, break_on_hyphens=False) or [""]
    column = layout.column(align=True)
    column.scale_y = 0.8  # the lines of one text, closer than separate labels
    for k, line in enumerate(lines):
        column.label(text=line, icon=icon if k == 0 else "BLANK1")


def status(prefs) -> engine.EngineStatus:
    """Which engine the add-on's preferences ``prefs`` (None: the defaults) give now, kept
    a moment: the panel redraws often."""
    return engine.cached_status(prefs.engine if prefs else "AUTO",
                                prefs.executable if prefs else "")


def draw_engine(layout, context, prefs, *, full: bool = False) -> None:
    """Which engine computes, or what is missing and the button that fixes it; an
    install's progress and its result: ``full`` (the add-on's preferences) the whole
    line, else (the narrow panel) what failed, the engine's line saying what worked.
    ``prefs``: the add-on's preferences (None: the defaults)."""
    now = status(prefs)
    folder_there = install.blender_site_folder().is_dir()
    box = layout.box()
    box.alert = not now.ready
    _wrapped(box, context, now.text if full else now.brief,
             "CHECKMARK" if now.ready else "ERROR")
    progress = install.progress
    if progress.running:
        _wrapped(box, context, f"Installing: {progress.line}", "TIME")
        return
    if now.engine != "LIBRARY" or folder_there:
        row = box.row(align=True)
        row.operator("deftransfer.install_solver", icon="IMPORT",
                     text="Reinstall" if folder_there else "Install SciPy")
        if folder_there:
            row.operator("deftransfer.uninstall_solver", icon="TRASH")
    if progress.result and (full or progress.failed):  # what worked: the engine's line
        text = progress.result
        if not full and progress.failed:
            text = (text.split("; run by hand")[0] + " (the command to run by hand: in the "
                    "add-on's preferences)")
        _wrapped(box, context, text, "ERROR" if progress.failed else "INFO")

"""The Blender add-on's engines (deftransfer.blender.engine, no bpy): the library in
process and a deftransfer executable, whose errors the add-on reports as one line."""

from __future__ import annotations

import errno
import sys

import numpy as np
import pytest
from faults import Failing, seam


def test_the_blender_add_ons_engines_raise_one_line(inputs, tmp_path, monkeypatch):
    """Both engines of the add-on (the library in process; the executable, whose input
    files the engine writes first): the error the add-on reports is one line."""
    from helpers import MARKERS

    from deftransfer.blender.engine import ExecutableEngine, LibraryEngine, Messages
    from deftransfer.errors import OutputError
    from deftransfer.io import read_obj

    source, target = read_obj(inputs / "src.obj"), read_obj(inputs / "tgt.obj")
    markers = np.array([[i, i] for i in MARKERS])
    for engine in (LibraryEngine(), ExecutableEngine(sys.executable)):
        folder = tmp_path / type(engine).__name__
        with seam(monkeypatch, Failing("write", 1, errno.ENOSPC)), pytest.raises(
                OutputError, match=r"cannot write \(No space left on device\); free some "
                "space") as caught:
            engine.correspond(source, target, markers, folder, Messages())
        assert "\n" not in str(caught.value)
        assert not folder.exists() or not any(folder.rglob("*"))

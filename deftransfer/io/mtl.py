"""Wavefront material libraries (``.mtl``): the base colour of every material."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import MeshError, quoted
from ..mesh import DEFAULT_COLOR
from .input_files import read_bytes


def read_mtl(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Material name -> base colour, an RGBA (4,) float array, from ``Kd`` and ``d``/``Tr``.

    Raises
    ------
    MeshError
        The file is missing or unreadable, or a colour is not three numbers in [0, 1].
    """
    path = Path(path)
    text = read_bytes(path, MeshError, "material").decode("utf-8", errors="replace")
    colors: dict[str, np.ndarray] = {}
    current = None
    for number, line in enumerate(text.splitlines(), 1):
        parts = line.split("#", 1)[0].split()
        if not parts:
            continue
        key, values = parts[0].lower(), parts[1:]
        if key == "newmtl":
            current = " ".join(values)
            colors[current] = np.array(DEFAULT_COLOR)
            continue
        if current is None or key not in ("kd", "d", "tr"):
            continue
        want = 3 if key == "kd" else 1
        try:
            x = np.array(values[:want], dtype=np.float64)
        except ValueError:
            x = np.zeros(0)
        if len(x) != want or not np.isfinite(x).all():
            raise MeshError(f"{path}: line {number}: {parts[0]} needs {want} number"
                            f"{'s' if want > 1 else ''}, found {quoted(line.strip())}")
        x = np.clip(x, 0.0, 1.0)
        if key == "kd":
            colors[current][:3] = x
        else:
            colors[current][3] = x[0] if key == "d" else 1.0 - x[0]
    return colors

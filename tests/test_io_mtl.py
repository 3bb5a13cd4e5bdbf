import numpy as np
import pytest

from deftransfer.errors import MeshError
from deftransfer.io import read_mtl


def test_base_colours_from_kd_and_opacity(tmp_path):
    (tmp_path / "m.mtl").write_text(
        "# materials\nnewmtl red\nKa 1 1 1\nKd 1 0 0\nd 0.25\n\nnewmtl glass  pane\nTr 0.75\n"
        "newmtl bright\nKd 2 0.5 -1  # clipped to [0, 1]\n")
    colors = read_mtl(tmp_path / "m.mtl")
    np.testing.assert_allclose(colors["red"], [1, 0, 0, 0.25])
    np.testing.assert_allclose(colors["glass pane"], [0.8, 0.8, 0.8, 0.25])
    np.testing.assert_allclose(colors["bright"], [1, 0.5, 0, 1])


def test_bad_colour_names_the_line(tmp_path):
    (tmp_path / "m.mtl").write_text("newmtl a\nKd 1 x 0\n")
    with pytest.raises(MeshError, match=r"m\.mtl: line 2: Kd needs 3 numbers, found 'Kd 1 x 0'"):
        read_mtl(tmp_path / "m.mtl")

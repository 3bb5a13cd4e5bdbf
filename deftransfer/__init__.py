"""deftransfer: deformation transfer for triangle meshes (Sumner & Popovic 2004).

The library works on plain arrays ``V (n, 3)`` and ``F (m, 3)``: a correspondence from
marker pairs (:func:`correspond`), then a solver factorised once (:class:`Transfer`) that
gives the target in each source pose. Here the target is the source (an octahedron) made
twice as big and moved; a pose that stretches the source gives the target stretched:

>>> import numpy as np
>>> from deftransfer import Transfer, correspond
>>> Vs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
>>> Fs = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4],
...                [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
>>> Vt, Ft = 2 * Vs + [0, 0, 3], Fs
>>> M = np.array([[0, 0], [1, 1], [2, 2], [4, 4]])  # (source vertex, target vertex)
>>> corr = correspond(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=M)
>>> len(corr.pairs), corr.similarity.summary()
(8, 'scale 2, rotation 0.0 deg')
>>> solver = Transfer(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft,
...                   pairs=corr.pairs, markers=corr.markers, similarity=corr.similarity)
>>> V_pose = Vs * [1.0, 1.5, 1.0]  # the source stretched upward
>>> bool(np.allclose(solver.transfer(V_pose), 2 * V_pose + [0, 0, 3]))
True

The commands on files (what the CLI runs) are in :mod:`deftransfer.commands`, their
options in :mod:`deftransfer.settings`.

The names below are imported on first use, so ``deftransfer --help`` and
``--version`` answer without loading SciPy.
"""

from __future__ import annotations

from .lazy import lazy_attributes, public_names

__version__ = "0.1.0"

#: Each module -> the public names it defines.
_LAZY = {
    "correspondence": ("Correspondence", "correspond"),
    "errors": ("DeftransferError", "DeftransferWarning"),
    "settings": ("Settings",),
    "transfer": ("Transfer", "transfer_poses"),
}

__all__ = [*public_names(_LAZY), "__version__"]


__getattr__, __dir__ = lazy_attributes(__name__, globals(), _LAZY)

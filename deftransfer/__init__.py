"""deftransfer: deformation transfer for triangle meshes (Sumner & Popovic 2004).

The library works on plain arrays ``V (n, 3)`` and ``F (m, 3)``::

    from deftransfer import correspond, Transfer
    corr = correspond(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=M)
    solver = Transfer(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft,
                      pairs=corr.pairs, markers=corr.markers, similarity=corr.similarity)
    V_target_posed = solver.transfer(V_source_posed)

The names below are imported on first use, so ``deftransfer --help`` and
``--version`` answer without loading SciPy.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_LAZY = {
    "Correspondence": "correspondence",
    "correspond": "correspondence",
    "DeftransferError": "errors",
    "DeftransferWarning": "errors",
    "DeftransferNote": "errors",
    "Settings": "settings",
    "Transfer": "transfer",
    "transfer_poses": "transfer",
}

__all__ = [*_LAZY, "__version__"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module = importlib.import_module(f".{_LAZY[name]}", __name__)
        return getattr(module, name)
    raise AttributeError(f"module 'deftransfer' has no attribute {name!r}")

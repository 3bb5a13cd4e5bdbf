"""deftransfer: deformation transfer for triangle meshes (Sumner & Popovic 2004).

The library works on plain arrays ``V (n, 3)`` and ``F (m, 3)``::

    from deftransfer import correspond, Transfer
    corr = correspond(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft, markers=M)
    solver = Transfer(V_source=Vs, F_source=Fs, V_target=Vt, F_target=Ft,
                      pairs=corr.pairs, markers=corr.markers)
    V_target_posed = solver.transfer(V_source_posed)
"""

__version__ = "0.1.0"

from .correspondence import Correspondence, correspond  # noqa: E402
from .errors import DeftransferError, DeftransferWarning  # noqa: E402
from .settings import Settings  # noqa: E402
from .transfer import Transfer, transfer  # noqa: E402

__all__ = [
    "Correspondence",
    "DeftransferError",
    "DeftransferWarning",
    "Settings",
    "Transfer",
    "correspond",
    "transfer",
    "__version__",
]

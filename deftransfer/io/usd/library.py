"""usd-core (``pxr``), the optional extra ``usd``, imported on first use; its errors as
ours; USD's file suffixes."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ...errors import ConfigError, printable

#: The file suffixes of USD, by format name (``usd`` is a crate, binary, file).
SUFFIXES = {"usd": ".usd", "usdc": ".usdc", "usda": ".usda", "usdz": ".usdz"}

_INSTALL = "install the extra: pip install 'deftransfer[usd]' (usd-core)"


def pxr_modules(what: str, error: type[Exception] = ConfigError) -> Any:
    """``pxr`` (usd-core), imported on first use: it is an optional extra.

    Raises
    ------
    ConfigError (or ``error``)
        usd-core is not installed.
    """
    try:
        import pxr.Gf  # noqa: F401
        import pxr.Sdf  # noqa: F401
        import pxr.Tf  # noqa: F401
        import pxr.Usd  # noqa: F401
        import pxr.UsdGeom  # noqa: F401
        import pxr.UsdShade  # noqa: F401
        import pxr.UsdSkel  # noqa: F401
        import pxr.Vt  # noqa: F401
    except ImportError as err:
        raise error(f"{what} needs usd-core, which is not installed: {_INSTALL}") from err
    return pxr


@contextlib.contextmanager
def usd_errors(path: Path, error: type[Exception]) -> Iterator[None]:
    """usd-core's errors (``Tf.ErrorException``) as ``error`` naming ``path``."""
    pxr = pxr_modules("reading USD", error)
    try:
        yield
    except pxr.Tf.ErrorException as err:
        first = str(err).strip().splitlines()
        why = next((ln.strip() for ln in first if ln.strip() and "Error in" not in ln),
                   "usd-core could not read it")
        raise error(f"{path}: not a readable USD file ({printable(why)[:200]})") from err

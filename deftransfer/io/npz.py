"""NumPy ``.npz`` archives, written byte-identically for equal inputs."""

from __future__ import annotations

import io
import zipfile

import numpy as np


def npz_bytes(**arrays: np.ndarray) -> bytes:
    """An ``.npz`` archive (readable by ``np.load``) that is byte-identical for equal inputs.

    ``np.savez`` stamps every member with the current time; this writes fixed stamps.
    """
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name, value in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


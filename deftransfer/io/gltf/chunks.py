"""The pieces of a glb being written: its binary chunk's views and accessors built up one
array at a time (streamed to a scratch file), the weights animation of a sequence, and
the file's header and JSON chunk.
"""

from __future__ import annotations

import io
import json
import struct
from collections.abc import Iterable
from typing import BinaryIO

import numpy as np

from .asset import BIN_CHUNK, JSON_CHUNK, MAGIC

FLOAT, UINT = 5126, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963


class Chunks:
    """The binary chunk, its buffer views and accessors, built up one array at a time:
    the bytes go to ``out`` as they come (a scratch file: see :class:`_GlbSink`)."""

    def __init__(self, out: BinaryIO) -> None:
        self.out = out
        self.length = 0
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def view(self, data: np.ndarray, target: int | None = None) -> int:
        return self.view_of([data], data.nbytes, target)

    def view_of(self, blocks: Iterable[np.ndarray], nbytes: int,
                target: int | None = None) -> int:
        """A buffer view of ``nbytes`` bytes written a block at a time."""
        view = {"buffer": 0, "byteOffset": self.length, "byteLength": nbytes}
        if target is not None:
            view["target"] = target
        for block in blocks:
            self.out.write(block.tobytes())
        self.length += nbytes  # 4-byte elements: every view stays aligned
        self.views.append(view)
        return len(self.views) - 1

    def accessor(self, X: np.ndarray, kind: str, *, target: int | None = None,
                 bounds: bool = False, sparse: bool = False) -> int:
        """An accessor of the rows of X; with ``sparse``, only its non-zero rows are
        stored (a sparse accessor) when that is smaller, none at all when there are none."""
        data = np.ascontiguousarray(X, "<u4" if X.dtype.kind in "iu" else "<f4")
        flat = data.reshape(len(data), -1)
        acc: dict = {"componentType": UINT if data.dtype.kind == "u" else FLOAT,
                     "count": len(data), "type": kind}
        moved = np.flatnonzero((flat != 0).any(axis=1)) if sparse else None
        if moved is not None and len(moved) * (4 + flat.shape[1] * 4) < data.nbytes:
            if len(moved):  # none: an accessor without data is all zeros
                acc["sparse"] = {
                    "count": len(moved),
                    "indices": {"bufferView": self.view(moved.astype("<u4")),
                                "componentType": UINT},
                    "values": {"bufferView": self.view(np.ascontiguousarray(flat[moved]))},
                }
        else:
            acc["bufferView"] = self.view(data, target)
        if bounds:
            acc["min"] = flat.min(0).tolist()
            acc["max"] = flat.max(0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1


def unit(N: np.ndarray) -> np.ndarray:
    """Rows of N scaled to length 1; zero rows (degenerate corners) point along +z."""
    length = np.linalg.norm(N, axis=1, keepdims=True)
    out = np.divide(N, length, out=np.zeros_like(N), where=length > 0)
    out[length[:, 0] == 0] = (0.0, 0.0, 1.0)
    return out



#: Bytes copied at a time from the scratch file into the glb.
COPY_BYTES = 1 << 22


def scratch(fh: BinaryIO) -> BinaryIO:
    """A scratch file for the binary chunk: the staged file's own (in its staging folder,
    written as it is: see :meth:`~deftransfer.output.filesystem.StagedFile.scratch`), else in
    memory."""
    scratch = getattr(fh, "scratch", None)
    return scratch() if callable(scratch) else io.BytesIO()


def weights_animation(chunks: Chunks, P: int, fps: float, *, node: int) -> dict:
    """The animation of a sequence: pose ``i`` alone (weight 1) from time ``i / fps`` on
    (STEP), the (P, P) identity of its weights written a block of rows at a time."""
    times = np.arange(P, dtype=np.float32) / np.float32(fps)
    rows = max(1, COPY_BYTES // (4 * P))
    blocks = (np.eye(min(rows, P - i), P, i, dtype=np.float32) for i in range(0, P, rows))
    inputs = chunks.accessor(times, "SCALAR", bounds=True)
    view = chunks.view_of(blocks, 4 * P * P)
    chunks.accessors.append({"componentType": FLOAT, "count": P * P, "type": "SCALAR",
                             "bufferView": view})
    return {
        "name": "poses",
        "samplers": [{"input": inputs, "output": len(chunks.accessors) - 1,
                      "interpolation": "STEP"}],
        "channels": [{"sampler": 0, "target": {"node": node, "path": "weights"}}],
    }


def glb_head(doc: dict, length: int) -> bytes:
    """The start of a glb file: its header, the JSON chunk of ``doc``, and the header of
    a binary chunk of ``length`` bytes (which follow)."""
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    total = 12 + 8 + len(text) + 8 + length
    return b"".join([MAGIC, struct.pack("<II", 2, total), struct.pack("<II", len(text), JSON_CHUNK),
                     text, struct.pack("<II", length, BIN_CHUNK)])


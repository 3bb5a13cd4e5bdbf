"""Poses read lazily: a (P, n, 3) stack whose frames are read from their file on demand.

A clip of thousands of frames does not fit in memory next to its results, so a
pose reader returns a :class:`Frames` instead of an array: it has the stack's
``shape`` and gives float64 arrays for the frames asked for (``frames[i:j]``, an
index, or an array of indices), reading only those. ``np.asarray(frames)`` reads
them all (for small stacks and tests).

The frames of a point cache or of an uncompressed ``.npz`` member are read by
offset (a seek and a read per chunk, not a memory map that stays open: the pages
of a map count as the process's memory while it is mapped, and an open map keeps
the file from being replaced on Windows). A compressed member is read as a
stream, in order. An OBJ sequence reads one file per pose.

Examples
--------
>>> frames = ArrayFrames(np.arange(12.0).reshape(2, 2, 3))
>>> frames.shape, frames[1:].shape, float(frames[1][0, 0])
((2, 2, 3), (1, 2, 3), 6.0)
>>> StackedFrames([frames, frames.scaled(2.0)])[2:3][0, 0].tolist()
[0.0, 2.0, 4.0]
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

from ..errors import PoseError

#: Frames read at a time by :meth:`Frames.blocks` (a check of every frame, say).
BLOCK_BYTES = 1 << 25


class Frames:
    """A lazy (P, n, 3) stack of float64 poses (see the module notes).

    Subclasses give ``_read(start, stop)``: frames ``start`` to ``stop`` as a
    float64 array, in order of increasing ``start`` for the streams that need it.
    """

    def __init__(self, count: int, n: int) -> None:
        self._count, self._n = int(count), int(n)

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self._count, self._n, 3)

    @property
    def ndim(self) -> int:
        return 3

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(np.float64)

    def __len__(self) -> int:
        return self._count

    def _read(self, start: int, stop: int) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def __getitem__(self, key) -> np.ndarray:
        if isinstance(key, slice):
            start, stop, step = key.indices(self._count)
            if step == 1:
                return self._read(start, max(start, stop))
            key = np.arange(start, stop, step)
        if isinstance(key, (int, np.integer)):
            k = int(key) + (self._count if key < 0 else 0)
            if not 0 <= k < self._count:
                raise IndexError(f"frame {key} of {self._count}")
            return self._read(k, k + 1)[0]
        index = np.asarray(key, np.int64).reshape(-1)
        out = np.empty((len(index), self._n, 3))
        for k, i in enumerate(index):  # one read per frame asked for (a sample, in order)
            out[k] = self[int(i)]
        return out

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        V = self._read(0, self._count)
        return V if dtype is None else V.astype(dtype)

    def blocks(self, frames: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """``(start, frames[start : start + k])`` over the stack, ``k`` frames at a time
        (by default as many as fit in :data:`BLOCK_BYTES`)."""
        k = frames or max(1, BLOCK_BYTES // max(1, 24 * self._n))
        for start in range(0, self._count, k):
            yield start, self[start : start + k]

    def all_finite(self) -> bool:
        """True if every coordinate is a finite number (read a block at a time)."""
        return all(np.isfinite(block).all() for _, block in self.blocks())

    def scaled(self, factor: float) -> Frames:
        """These frames times ``factor`` (as ``np.asarray(self) * factor``, a block at a time)."""
        return ScaledFrames(self, factor)


class ArrayFrames(Frames):
    """Frames already in memory (an array, as a format that reads whole files gives)."""

    def __init__(self, V: np.ndarray) -> None:
        super().__init__(len(V), V.shape[1])
        self.V = V

    def _read(self, start: int, stop: int) -> np.ndarray:
        return np.asarray(self.V[start:stop], np.float64)


class FileFrames(Frames):
    """Frames stored in a file as ``count`` blocks of (n, 3) ``dtype`` values from ``offset``."""

    def __init__(self, path: Path, *, offset: int, count: int, n: int, dtype: str) -> None:
        super().__init__(count, n)
        self.path, self.offset, self.dtype_stored = Path(path), int(offset), np.dtype(dtype)

    def _read(self, start: int, stop: int) -> np.ndarray:
        k = stop - start
        frame = self._n * 3 * self.dtype_stored.itemsize
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self.offset + start * frame)
                V = np.fromfile(fh, self.dtype_stored, count=k * self._n * 3)
        except OSError as err:
            raise changed(self.path, err) from err
        if V.size != k * self._n * 3:
            raise changed(self.path, "it ends early")
        return V.reshape(k, self._n, 3).astype(np.float64)


def changed(path: Path, why: object) -> PoseError:
    """The error of a pose file that cannot be read again (moved, cut) during a transfer."""
    why = getattr(why, "strerror", None) or why
    return PoseError(f"{path}: cannot be read any more ({why}); it changed while the poses "
                     "were transferred: leave it as it is until the transfer ends")


class ZipMemberFrames(Frames):
    """Frames of a compressed ``.npz`` member, decompressed as a stream: frames are read
    in order (going back starts the stream again)."""

    def __init__(self, path: Path, member: str, *, data_offset: int, count: int, n: int,
                 dtype: str) -> None:
        super().__init__(count, n)
        self.path, self.member, self.data_offset = Path(path), member, int(data_offset)
        self.dtype_stored = np.dtype(dtype)
        self._stream = None
        self._at = 0

    def _open(self) -> None:
        self.close()
        try:
            self._zip = zipfile.ZipFile(self.path)
            self._stream = self._zip.open(self.member)
        except (OSError, KeyError, zipfile.BadZipFile) as err:
            raise changed(self.path, err) from err
        self._stream.read(self.data_offset)  # the .npy header
        self._at = 0

    def __del__(self) -> None:
        self.close()

    def close(self) -> None:
        if getattr(self, "_stream", None) is not None:
            self._stream.close()
            self._zip.close()
            self._stream = None

    def _read(self, start: int, stop: int) -> np.ndarray:
        frame = self._n * 3 * self.dtype_stored.itemsize
        if self._stream is None or start < self._at:
            self._open()
        while self._at < start:  # skip forward
            skip = min(start - self._at, max(1, BLOCK_BYTES // frame))
            self._stream.read(skip * frame)
            self._at += skip
        try:
            data = self._stream.read((stop - start) * frame)
        except (OSError, zipfile.BadZipFile) as err:
            raise changed(self.path, err) from err
        if len(data) != (stop - start) * frame:
            raise changed(self.path, f"its {self.member} ends early")
        self._at = stop
        if stop >= self._count:
            self.close()
        V = np.frombuffer(data, self.dtype_stored).reshape(stop - start, self._n, 3)
        return V.astype(np.float64)


class FileSequenceFrames(Frames):
    """One pose per file, read by ``read_one(path) -> (n, 3)`` when it is asked for.

    ``held`` (len(paths), n, 3) are the poses already read (when they were checked): they
    are given from memory until :meth:`release` (the reader of many files lets go of them
    past a memory budget, so a long sequence of files is not held).
    """

    def __init__(self, paths: Sequence[Path], n: int,
                 read_one: Callable[[Path], np.ndarray], held: np.ndarray | None = None) -> None:
        super().__init__(len(paths), n)
        self.paths, self.read_one = list(paths), read_one
        self._held = held

    @property
    def held_bytes(self) -> int:
        """Bytes of the poses held in memory."""
        return 0 if self._held is None else self._held.nbytes

    def release(self) -> None:
        """Read the poses from their files from now on."""
        self._held = None

    def _read(self, start: int, stop: int) -> np.ndarray:
        if self._held is not None:
            return self._held[start:stop].copy()
        out = np.empty((stop - start, self._n, 3))
        for k, path in enumerate(self.paths[start:stop]):
            out[k] = self.read_one(path)
        return out


class StackedFrames(Frames):
    """Several stacks one after the other (the poses of several files)."""

    def __init__(self, parts: Sequence[Frames], n: int | None = None) -> None:
        self.parts = [p for p in parts if len(p)]
        width = n if n is not None else (parts[0].shape[1] if parts else 0)
        super().__init__(sum(len(p) for p in self.parts), width)
        self._starts = np.cumsum([0] + [len(p) for p in self.parts])

    def _read(self, start: int, stop: int) -> np.ndarray:
        out = np.empty((stop - start, self._n, 3))
        for part, lo in zip(self.parts, self._starts[:-1], strict=True):
            a, b = max(start, lo), min(stop, lo + len(part))
            if a < b:
                out[a - start : b - start] = part[a - lo : b - lo]
        return out


class ScaledFrames(Frames):
    """``frames`` times ``factor``."""

    def __init__(self, frames: Frames, factor: float) -> None:
        super().__init__(len(frames), frames.shape[1])
        self.frames, self.factor = frames, factor

    def _read(self, start: int, stop: int) -> np.ndarray:
        return self.frames[start:stop] * self.factor

"""Progress of the long steps on stderr: bars on a terminal, plain lines elsewhere.

The pipeline reports its steps here (reading poses, the correspondence's
iterations, the factorisation, writing); the method's functions take a callback
instead and know nothing of the display.
"""

from __future__ import annotations

import contextlib
import time


class Progress:
    """Progress on stderr for steps that take more than ``delay`` seconds (none when quiet).

    On a terminal: tqdm bars with the rate and the time left. Elsewhere (a log file,
    a pipe, CI): plain lines, at most one every ``interval`` seconds and a last one
    when the step ends, never ``\\r`` redraws.
    """

    def __init__(self, quiet: bool, *, stream=None, delay: float = 1.0,
                 interval: float = 10.0) -> None:
        self.quiet = quiet
        self.stream = stream
        self.delay = delay
        self.interval = interval

    def _stream(self):
        import sys

        return self.stream if self.stream is not None else sys.stderr

    def _terminal(self) -> bool:
        isatty = getattr(self._stream(), "isatty", None)
        return bool(isatty and isatty())

    def bar(self, total: int, desc: str, unit: str = "step"):
        """A bar for ``total`` steps, used as ``with progress.bar(...) as bar: bar.update()``."""
        if self.quiet:  # not even imported: tqdm costs 70 ms of start-up
            return NoBar()
        if not self._terminal():
            return LineBar(self._stream(), total, desc, unit, self.delay, self.interval)
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, delay=self.delay, leave=False, unit=unit,
                    dynamic_ncols=True, file=self._stream(),
                    bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} "
                    "[{elapsed} elapsed, {remaining} left, {rate_fmt}]")

    @contextlib.contextmanager
    def step(self, desc: str):
        """One long call with no steps to count (a factorisation): its elapsed time, on
        a terminal redrawn every half second once it passes ``delay``; elsewhere one
        line when it ends."""
        if self.quiet:
            yield
            return
        t0 = time.perf_counter()
        if not self._terminal():
            yield
            elapsed = time.perf_counter() - t0
            if elapsed >= self.delay:
                _write_line(self._stream(), f"{desc}: done in {_duration(elapsed)}")
            return
        import threading

        from tqdm import tqdm

        done = threading.Event()
        bar = tqdm(total=None, desc=desc, delay=self.delay, leave=False, file=self._stream(),
                   dynamic_ncols=True, bar_format="{desc}: {elapsed} elapsed")

        def redraw() -> None:
            if not done.wait(self.delay):
                while not done.wait(0.5):
                    bar.refresh()

        thread = threading.Thread(target=redraw, daemon=True)
        thread.start()
        try:
            yield
        finally:
            done.set()
            thread.join()
            bar.close()


def _write_line(stream, text: str) -> None:
    stream.write(text + "\n")
    stream.flush()


def _duration(seconds: float) -> str:
    return f"{seconds:.1f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


class LineBar:
    """A progress bar as plain lines: ``desc: 3/8 steps, 1.2 s/step, about 6 s left``."""

    def __init__(self, stream, total: int, desc: str, unit: str, delay: float,
                 interval: float) -> None:
        self.stream, self.total, self.desc, self.unit = stream, total, desc, unit
        self.delay, self.interval = delay, interval
        self.n = 0
        self.t0 = time.perf_counter()
        self.last: float | None = None  # when the last line was written
        self.last_n = 0

    def __enter__(self) -> LineBar:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.last is not None and self.n != self.last_n:
            self._line(time.perf_counter())

    def update(self, n: int = 1) -> None:
        self.n += n
        now = time.perf_counter()
        if now - self.t0 < self.delay:
            return
        if self.last is None or now - self.last >= self.interval or self.n >= self.total:
            self._line(now)

    def _line(self, now: float) -> None:
        elapsed = now - self.t0
        text = f"{self.desc}: {self.n}/{self.total} {self.unit}s"
        if self.n:
            per = elapsed / self.n
            text += f", {_duration(per)}/{self.unit}" if per >= 1 else \
                f", {1 / per:.1f} {self.unit}s/s"
            left = (self.total - self.n) * per
            text += f", about {_duration(left)} left" if self.n < self.total else \
                f", done in {_duration(elapsed)}"
        _write_line(self.stream, text)
        self.last, self.last_n = now, self.n


class NoBar:
    """What a tqdm bar offers the pipeline, doing nothing."""

    def __enter__(self) -> NoBar:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def update(self, n: int = 1) -> None:
        pass

"""SIGINT and SIGTERM stop a command cleanly: raised as :class:`Stopped` in the main
thread, so that every ``finally`` and ``with`` on the way out runs (staged temporary
files are removed, results are committed whole or not at all); :func:`stop_status`
gives the exit status (130, 143) and the line the CLI prints on stderr.
"""

from __future__ import annotations

import _thread
import contextlib
import signal
import threading
from collections.abc import Iterator
from types import FrameType


class Stopped(BaseException):
    """Raised in the main thread by SIGTERM or SIGINT, so that every ``finally`` and
    ``with`` on the way out runs (staged temporary files are removed)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


#: Exit status and message per signal (128 + the signal number, as shells report it);
#: SIGTERM only where the system has it. Ctrl-C is SIGINT everywhere (exit 130).
STOPS = {getattr(signal, name): stop for name, stop in
          (("SIGINT", (130, "interrupted")), ("SIGTERM", (143, "terminated")))
          if hasattr(signal, name)}


#: How soon a stop that came inside an import is tried again (seconds).
RETRY_STOP = 0.02

#: Of each :func:`stop_on_signals` block, innermost last: raise the stop that came
#: inside an import and waits, if one does (:func:`raise_waiting_stop`).
_WAITING_STOPS: list = []


#: importlib's own modules (frozen ones are named so until ``importlib`` is imported).
_IMPORT_SYSTEM = ("importlib._bootstrap", "importlib._bootstrap_external",
                  "_frozen_importlib", "_frozen_importlib_external")


def _importing(frame: FrameType | None) -> bool:
    """True if ``frame`` runs inside an import (importlib's code is among its callers)."""
    while frame is not None:
        if frame.f_globals.get("__name__") in _IMPORT_SYSTEM:
            return True
        frame = frame.f_back
    return False


@contextlib.contextmanager
def stop_on_signals() -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`Stopped` (once: a repeat while cleaning up is
    ignored, so the clean-up finishes); the previous handlers come back afterwards.

    A signal that comes while a module is being imported is raised once the import is
    over (tried again every :data:`RETRY_STOP` seconds, and at the latest when the
    block ends): an exception raised inside an import can crash the process. orjson's
    module initialisation (plotly's JSON engine, imported as the first page is written)
    does not check the imports it makes itself, and a stop raised inside its import of
    zoneinfo made it read a null pointer (SIGSEGV, exit -11, no message) or, going on
    importing with the exception set, wait forever for importlib's module lock.
    """
    if threading.current_thread() is not threading.main_thread():
        yield  # signals go to the main thread; a CLI run from another one keeps the defaults
        return
    stopped: list[int] = []
    waiting: list[int] = []  # the signal that came inside an import, not raised yet
    timers: list[threading.Timer] = []
    scheduled = threading.Event()  # a retry is on its way
    closing = False

    def retry() -> None:
        scheduled.clear()
        _thread.interrupt_main(waiting[0])  # runs the handler again, in the main thread

    def handler(signum: int, frame: FrameType | None) -> None:
        if stopped or closing:
            return
        if _importing(frame):
            if not waiting:
                waiting.append(signum)
            if not scheduled.is_set():
                scheduled.set()
                timers.append(threading.Timer(RETRY_STOP, retry))
                timers[-1].daemon = True
                timers[-1].start()
            return
        stopped.append(signum)
        raise Stopped(waiting[0] if waiting else signum)

    def raise_waiting() -> None:
        if waiting and not stopped and not closing:
            stopped.append(waiting[0])
            raise Stopped(waiting[0])

    previous = {s: signal.signal(s, handler) for s in STOPS}
    _WAITING_STOPS.append(raise_waiting)
    ok = False
    try:
        yield
        ok = True
    finally:
        _WAITING_STOPS.remove(raise_waiting)
        try:
            closing = True
            for timer in timers:
                timer.cancel()
                timer.join()  # a retry that fired runs the handler here, which ignores it
            if ok and waiting and not stopped:
                raise Stopped(waiting[0])
        finally:
            for s, h in previous.items():
                signal.signal(s, h)


def raise_waiting_stop() -> None:
    """Raise now the stop that came inside an import and waits for it to end, if one
    does (in the main thread, within :func:`stop_on_signals`). A commit calls it before
    anything is renamed, so a run told to stop writes nothing and prints nothing, however
    soon it gets there after the import (its retry comes :data:`RETRY_STOP` later)."""
    if _WAITING_STOPS and threading.current_thread() is threading.main_thread():
        _WAITING_STOPS[-1]()


def stop_in_chain(err: BaseException) -> BaseException | None:
    """The :class:`Stopped` or KeyboardInterrupt that caused ``err``, if one did."""
    seen: set[int] = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, (Stopped, KeyboardInterrupt)):
            return err
        seen.add(id(err))
        err = err.__cause__ or err.__context__
    return None


def stop_status(err: BaseException) -> tuple[int, str]:
    """The exit status of a stop by SIGINT or SIGTERM, and the line that says so."""
    signum = err.signum if isinstance(err, Stopped) else signal.SIGINT
    code, what = STOPS[signum]
    return code, f"deftransfer: {what} ({signal.Signals(signum).name})"

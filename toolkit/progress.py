"""Progress and status lines for long work, and clean interruption with Ctrl-C.

:class:`Progress` reports a run of samples (a throttled status line or a callback),
:class:`BuildStatus` says what a slow build step is doing and how long it took, and
:class:`InterruptFlag` turns Ctrl-C into a flag a run checks between chunks. Simulation,
co-simulation, code generation and the commands all use these. A bottom module: it imports
nothing from the toolkit.
"""

from __future__ import annotations

import signal
import sys
import threading
import time as _time
from typing import Callable, TextIO

#: Seconds a code generation or compilation may take before it says on stderr what it is doing
#: (and, when done, how long it took); quicker ones, e.g. cached builds, stay silent.
STATUS_AFTER = 2.0


def status_line(text: str, stream: TextIO | None = None) -> None:
    """Write ``text`` as one finished line to ``stream`` (default: stderr, looked up at call time
    so that redirection and capture work) and flush it."""
    stream = stream or sys.stderr
    stream.write(text + "\n")
    stream.flush()


class Progress:
    """Progress of a run of ``total`` samples named ``name``, reported by calling it.

    ``spec`` is True (a status line on stderr, throttled to 5 updates a second on a terminal,
    where ``\\r`` rewrites it in place; only the final line in a log file), False (silent) or a
    callback ``fn(done, total)`` that gets every report. ``progress(done, final=False, note="")``
    reports ``done`` samples; ``final`` forces the line out and ends it, ``note`` is appended.
    """

    def __init__(self, spec: bool | Callable[[int, int], None], name: str, total: int):
        self.fn = spec if callable(spec) else None
        self.show = bool(spec) and self.fn is None
        self.name, self.total = name, total
        self.start = self.last = _time.perf_counter()

    def __call__(self, done: int, final: bool = False, note: str = "") -> None:
        if self.fn is not None:
            self.fn(done, self.total)
            return
        if not self.show:
            return
        now = _time.perf_counter()
        # a log file gets the final line only; a terminal a live line 5 times a second
        if not final and (now - self.last < 0.2 or not sys.stderr.isatty()):
            return
        self.last = now
        elapsed = now - self.start
        rate = done / elapsed if elapsed > 0 else 0.0
        eta = (self.total - done) / rate if rate > 0 else float("nan")
        tail = f"done in {elapsed:.1f} s" if final else f"ETA {eta:.1f} s"
        sys.stderr.write(f"\r{self.name}: {done}/{self.total} samples "
                         f"({100.0 * done / self.total:5.1f} %), {rate:,.0f} samples/s, "
                         f"{tail}{note}   ")
        if final:
            sys.stderr.write("\n")
        sys.stderr.flush()


class BuildStatus:
    """Context manager that reports a slow build step on stderr.

    If the step is still running ``after`` seconds (default :data:`STATUS_AFTER`) after it
    started, ``"toolkit: <what> ..."`` is written; when it ends, ``"toolkit: <what>: done in
    <s> s"`` follows (or ``failed after``). A step quicker than ``after`` writes nothing.
    """

    def __init__(self, what: str, after: float | None = None, stream=None):
        self.what = what
        self.after = STATUS_AFTER if after is None else after
        self.stream = stream
        self._lock = threading.Lock()
        self._shown = False
        self._timer: threading.Timer | None = None

    def _write(self, text: str) -> None:
        status_line(f"toolkit: {text}", self.stream)

    def _show(self) -> None:
        with self._lock:
            if not self._shown:
                self._shown = True
                self._write(f"{self.what} ...")

    def __enter__(self) -> "BuildStatus":
        self._start = _time.perf_counter()
        if self.after <= 0:
            self._show()
        else:
            self._timer = threading.Timer(self.after, self._show)
            self._timer.daemon = True
            self._timer.start()
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        elapsed = _time.perf_counter() - self._start
        if self._timer is not None:
            self._timer.cancel()
        if elapsed >= self.after:
            self._show()
        with self._lock:
            if self._shown:
                outcome = ("done in" if exc_type is None else "interrupted after"
                           if issubclass(exc_type, KeyboardInterrupt) else "failed after")
                self._write(f"{self.what}: {outcome} {elapsed:.1f} s")
        return False


class InterruptFlag:
    """A context manager that turns Ctrl-C into a flag, so a long run stops cleanly.

    Inside ``with InterruptFlag() as stop:`` a SIGINT sets ``stop.set`` instead of raising
    KeyboardInterrupt; the run checks it between chunks (or steps) and returns what it has. The
    previous handler is restored on exit. Signal handlers exist only in the main thread: in
    another thread the flag never sets and Ctrl-C behaves as usual.
    """

    def __init__(self):
        self.set = False
        self._old = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def _handler(self, signum, frame):
        self.set = True

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


__all__ = ["Progress", "BuildStatus", "InterruptFlag", "status_line", "STATUS_AFTER"]

"""The injected clock: monotonic and wall time in integer nanoseconds; no scheduling logic.

Everything that needs the time takes a ``Clock``; tests pass a ``FakeClock`` and move it by hand.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    """Where capd reads the time and waits."""

    def now_ns(self) -> int:
        """Monotonic time in nanoseconds (the frame clock)."""
        ...

    def wall_ns(self) -> int:
        """Wall-clock time in nanoseconds since the Unix epoch."""
        ...

    def wait(self, seconds: float, cancel: threading.Event | None = None) -> bool:
        """Wait up to ``seconds``; return True early if ``cancel`` is set."""
        ...


class MonotonicClock:
    """The real clock: ``time.monotonic_ns`` and ``time.time_ns``."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def wall_ns(self) -> int:
        return time.time_ns()

    def wait(self, seconds: float, cancel: threading.Event | None = None) -> bool:
        if cancel is None:
            time.sleep(max(seconds, 0.0))
            return False
        return cancel.wait(max(seconds, 0.0))


class FakeClock:
    """A clock that moves only when told to: ``advance`` or ``wait`` moves it forward."""

    def __init__(self, start_ns: int = 1_000_000_000, wall_offset_ns: int = 1_700_000_000 * 10**9) -> None:
        self._now_ns = start_ns
        self._wall_offset_ns = wall_offset_ns
        self._lock = threading.Lock()

    def now_ns(self) -> int:
        with self._lock:
            return self._now_ns

    def wall_ns(self) -> int:
        with self._lock:
            return self._now_ns + self._wall_offset_ns

    def advance(self, seconds: float) -> None:
        """Move the clock forward by ``seconds``."""
        with self._lock:
            self._now_ns += round(seconds * 1e9)

    def wait(self, seconds: float, cancel: threading.Event | None = None) -> bool:
        if cancel is not None and cancel.is_set():
            return True
        self.advance(max(seconds, 0.0))
        return False

"""A progress bar on stderr for work that takes more than a second, on a terminal only; no work here.

``ProgressBar(label)(done, total)`` redraws one line at most ten times a second once the work has
run for ``delay_s``; when stderr is not a terminal (a pipe, a log, CI) it writes nothing. The time
is injected (``clock``) so tests need no sleeps.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO

_WIDTH = 25
_REDRAW_S = 0.1


class ProgressBar:
    """Call with ``(done, total)`` as work goes on, and ``finish()`` at the end."""

    def __init__(
        self,
        label: str,
        *,
        enabled: bool | None = None,
        stream: TextIO | None = None,
        clock: Callable[[], float] = time.monotonic,
        delay_s: float = 1.0,
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.label = label
        self.clock = clock
        self.started = clock()
        self.delay_s = delay_s
        self._drawn_at: float | None = None

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        now = self.clock()
        if now - self.started < self.delay_s and done < total:
            return
        if self._drawn_at is not None and now - self._drawn_at < _REDRAW_S and done < total:
            return
        if self._drawn_at is None and done >= total and now - self.started < self.delay_s:
            return  # finished within the delay: never shown
        self._drawn_at = now
        fraction = min(max(done / total, 0.0), 1.0) if total > 0 else 1.0
        filled = round(fraction * _WIDTH)
        self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (_WIDTH - filled)}] {done}/{total}")
        self.stream.flush()

    def finish(self) -> None:
        if self.enabled and self._drawn_at is not None:
            self.stream.write("\n")
            self.stream.flush()

"""A simulated unit's output line: bytes released at the pace its baud rate allows; not a device.

A model queues what the unit says with ``send`` and ``poll`` returns what has finished going out
by a given time. Data records may be refused (``drop_late``) when the line is more than one
cycle behind, which is what a unit does with solutions its line cannot carry; replies to
commands always wait their turn. Ten bits per byte (8N1).
"""

from __future__ import annotations

import math
from collections import deque


class SerialLine:
    """The unit-to-host direction of a serial line (or a USB pipe, with a very high ``baud``)."""

    def __init__(self, baud: int) -> None:
        self.baud = baud
        self._out: deque[tuple[int, bytes]] = deque()  # (fully sent at, bytes)
        self._free_ns = 0

    def byte_time_ns(self, count: int) -> int:
        return math.ceil(count * 10 * 1e9 / self.baud)

    def send(self, data: bytes, ready_ns: int, drop_late_ns: float | None = None) -> bool:
        """Queue ``data`` ready at ``ready_ns``; refuse it (False) if it would start more than
        ``drop_late_ns`` after being ready."""
        start = max(ready_ns, self._free_ns)
        if drop_late_ns is not None and start - ready_ns > drop_late_ns:
            return False
        self._free_ns = start + self.byte_time_ns(len(data))
        self._out.append((self._free_ns, data))
        return True

    def poll(self, now_ns: int) -> bytes:
        """Everything fully sent by ``now_ns``."""
        out = bytearray()
        while self._out and self._out[0][0] <= now_ns:
            out += self._out.popleft()[1]
        return bytes(out)

    def next_event_ns(self) -> int | None:
        return self._out[0][0] if self._out else None

    def clear(self) -> None:
        """Drop whatever is still queued (a unit reset mid-sentence)."""
        self._out.clear()

"""A blocking read cut into short slices so that ``cancel`` is noticed; the loop only, no device I/O.

hidapi and pyusb reads block for a timeout and cannot be woken, so the HID and USB links wait in
slices of ``SLICE_S`` and look at their cancel flag between them.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

SLICE_S = 0.05  # a blocked read wakes this often to notice ``cancel``


def read_in_slices(read_slice: Callable[[int], bytes], timeout_s: float, cancelled: threading.Event) -> bytes:
    """``read_slice(timeout_ms)`` until it returns bytes, ``timeout_s`` runs out (b"") or
    ``cancelled`` is set (b"", and the flag is cleared for the next read)."""
    deadline = time.monotonic() + max(timeout_s, 0.0)
    while True:
        if cancelled.is_set():
            cancelled.clear()
            return b""
        remaining = deadline - time.monotonic()
        # Never 0 ms: to libusb and hidapi that means "wait for ever".
        data = read_slice(max(1, round(min(max(remaining, 0.0), SLICE_S) * 1000)))
        if data:
            return data
        if remaining <= SLICE_S:
            return b""

"""A link decorator that hands every chunk read to an observer, with its arrival time; no storage.

The take writer uses it to keep a device's raw bytes beside the frames; the driver never knows
it is there (pyserial's ``spy://`` idea, in-process).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

from capd.clock import Clock
from capd.drivers.links import Link, SelectableLink


class TeeLink:
    """``link``, with ``observe(t_host_ns, data)`` called for every non-empty read."""

    def __init__(self, link: Link, clock: Clock, observe: Callable[[int, bytes], None]) -> None:
        self.inner = link
        self.clock = clock
        self.observe = observe
        self.description = link.description

    def open(self) -> None:
        self.inner.open()

    def close(self) -> None:
        self.inner.close()

    def read(self, timeout_s: float) -> bytes:
        data = self.inner.read(timeout_s)
        if data:
            self.observe(self.clock.now_ns(), data)
        return data

    def descriptor(self) -> int | None:
        return self.inner.descriptor() if isinstance(self.inner, SelectableLink) else None

    def read_ready(self) -> bytes:
        data = cast(SelectableLink, self.inner).read_ready()  # called only when descriptor gave one
        if data:
            self.observe(self.clock.now_ns(), data)
        return data

    def write(self, data: bytes) -> None:
        self.inner.write(data)

    def discard_input(self) -> None:
        self.inner.discard_input()

    def cancel(self) -> None:
        self.inner.cancel()

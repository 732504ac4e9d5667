"""An in-memory link between a driver and a simulated unit, for tests with a fake clock; no pty.

Reads advance the fake clock to the unit's next event (never past the read's timeout), so a
driver and a simulator run deterministically, far faster than real time, in one thread.
"""

from __future__ import annotations

from capd.clock import FakeClock
from capd.errors import LinkClosed, LinkError
from capd.simulators.pty import SerialModel


class ModelLink:
    """A ``Link`` whose other end is a ``SerialModel`` driven by a ``FakeClock``."""

    def __init__(self, model: SerialModel, clock: FakeClock, description: str = "memory") -> None:
        self.model = model
        self.clock = clock
        self.description = description
        self.is_open = False
        self.unplugged = False  # a test sets this to pull the cable
        self.opens = 0
        self.written = bytearray()

    def open(self) -> None:
        if self.unplugged:
            raise LinkError(f"cannot open {self.description}: no such device")
        self.is_open = True
        self.opens += 1

    def close(self) -> None:
        self.is_open = False

    def _check(self) -> None:
        if self.unplugged:
            self.is_open = False
            raise LinkClosed(f"{self.description}: device went away")
        if not self.is_open:
            raise LinkError(f"{self.description} is not open")

    def read(self, timeout_s: float) -> bytes:
        self._check()
        now = self.clock.now_ns()
        data = self.model.poll(now)
        if data:
            return data
        deadline = now + round(timeout_s * 1e9)
        due = self.model.next_event_ns()
        target = deadline if due is None else min(max(due, now), deadline)
        self.clock.advance((target - now) / 1e9)
        return self.model.poll(self.clock.now_ns())

    def write(self, data: bytes) -> None:
        self._check()
        self.written += data
        self.model.receive(data, self.clock.now_ns())

    def discard_input(self) -> None:
        self._check()
        self.model.poll(self.clock.now_ns())

    def cancel(self) -> None:
        """Nothing blocks here: a read returns within its timeout of fake time."""

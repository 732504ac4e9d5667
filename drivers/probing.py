"""Asking a serial port who is there: the probe result and the helpers a family's probe uses; no family.

A family's record names its ``Probe``: a function that asks an opened link, at one baud rate,
questions that change nothing on the unit, and says what answered. ``capd devices --probe`` runs
every family's probe at each rate in turn (lowest ``probe_rank`` first).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from capd.clock import Clock, MonotonicClock
from capd.drivers.links import Link


@dataclass(frozen=True, slots=True)
class ProbeResult:
    """Which family answered on a port, at which rate, and what it says it is."""

    family: str
    baud: int
    model: str = ""

    def describe(self) -> str:
        model = f": {self.model}" if self.model else ""
        return f"{self.family} at {self.baud} baud{model}"


# (opened link, its baud rate, seconds to wait per answer, retry: other rates' noise may have
# reached the unit first) -> what answered, or None
Probe = Callable[[Link, int, float, bool], ProbeResult | None]


def listen(link: Link, seconds: float, clock: Clock | None = None) -> bytes:
    """Everything that arrives on ``link`` within ``seconds``."""
    clock = clock or MonotonicClock()
    deadline = clock.now_ns() + round(seconds * 1e9)
    data = bytearray()
    while (remaining := (deadline - clock.now_ns()) / 1e9) > 0:
        data += link.read(min(remaining, 0.05))
    return bytes(data)


def ask(link: Link, question: bytes, seconds: float) -> bytes:
    """Drop what is waiting, send ``question`` and return what arrives within ``seconds``."""
    link.discard_input()
    link.write(question)
    return listen(link, seconds)

"""Fault injection for simulated units: a model wrapper that misbehaves on a schedule; no protocol.

Every simulator can be told to misbehave the way real studio hardware does, with
``--fault KIND[@SECONDS][:ARG[:DURATION]]`` (repeatable) or ``sim://X?fault=K@T,K@T``; SECONDS
counts from the simulator's start. ``FaultInjector`` wraps a model and acts on the bytes in
both directions, so one implementation serves every family; the two faults that need the unit
itself (a reset, a sensor unplugged) call the model's ``power_cycle`` and ``connect_sensor``.
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol

from capd.clock import Clock
from capd.simulators.pty import garble

FAULT_KINDS: dict[str, str] = {
    "garbage": "a burst of junk bytes on the line (ARG: how many, default 64)",
    "torn": "the next record loses its middle third on the line",
    "reset": "the unit power-cycles: it forgets its set-up and stays silent until configured again",
    "unplug": "a sensor is unplugged (ARG: which, default the last; DURATION: until plugged back)",
    "silent": "the unit's output is lost for DURATION seconds (default 1), then carries on",
    "baud": "the unit switches to baud rate ARG (default 9600) for DURATION seconds (default: for good)",
}
_DEFAULT_SILENCE_S = 1.0
_DEFAULT_GARBAGE_BYTES = 64
_DEFAULT_OTHER_BAUD = 9600


@dataclass(frozen=True, slots=True)
class Fault:
    """One scheduled misbehaviour."""

    kind: str
    at_s: float = 0.0
    arg: str | None = None
    duration_s: float | None = None


def parse_fault(text: str) -> Fault:
    """``KIND[@SECONDS][:ARG[:DURATION]]``, e.g. ``silent@2::1.5``, ``unplug@3:2``, ``baud@1:9600:2``."""
    head, *rest = text.strip().split(":")
    kind, _, at = head.partition("@")
    if kind not in FAULT_KINDS:
        raise ValueError(f"unknown fault {kind!r} (known: {', '.join(FAULT_KINDS)})")
    if len(rest) > 2:
        raise ValueError(f"fault {text!r} has too many parts (KIND[@SECONDS][:ARG[:DURATION]])")
    try:
        at_s = float(at) if at else 0.0
        duration = float(rest[1]) if len(rest) > 1 and rest[1] else None
        arg = rest[0] if rest and rest[0] else None
        if arg is not None and kind in ("garbage", "unplug", "baud"):
            int(arg)
        if kind == "silent" and arg is not None and duration is None:
            duration, arg = float(arg), None  # ``silent@2:1.5`` reads as a duration
    except ValueError:
        raise ValueError(f"fault {text!r}: SECONDS and DURATION must be numbers, ARG an integer") from None
    return Fault(kind, at_s, arg, duration)


def parse_faults(text: str) -> list[Fault]:
    """A comma-separated list of faults (empty text: none)."""
    return [parse_fault(part) for part in text.split(",") if part.strip()]


class FaultableModel(Protocol):
    """A simulated unit that faults can act on."""

    baud: int

    @property
    def sensor_count(self) -> int: ...

    def receive(self, data: bytes, now_ns: int) -> None: ...

    def poll(self, now_ns: int) -> bytes: ...

    def next_event_ns(self) -> int | None: ...

    def set_origin(self, t_ns: int) -> None:
        """Start the simulated motion at ``t_ns``."""
        ...

    def power_cycle(self, now_ns: int) -> None:
        """Lose power and come back: forget the set-up, fall silent until configured."""
        ...

    def connect_sensor(self, sensor: int, connected: bool) -> None:
        """Plug sensor ``sensor`` (1-based) in or out."""
        ...


class FaultInjector:
    """A ``SerialModel`` around another that carries out a fault schedule.

    ``fired`` lists what happened, as (kind, time ns), so a test can check the driver's counters
    against it. The line rate the host must use stays the model's original ``baud``.
    """

    def __init__(self, model: FaultableModel, faults: list[Fault], origin_ns: int, seed: int = 7) -> None:
        self.model = model
        self.baud = model.baud
        self.sensor_count = model.sensor_count
        self.fired: list[tuple[str, int]] = []
        self._random = random.Random(seed)
        self._events: list[tuple[int, bool, Fault]] = []  # (when, is the end, fault)
        for fault in faults:
            start = origin_ns + round(fault.at_s * 1e9)
            self._events.append((start, False, fault))
            duration = fault.duration_s
            if fault.kind == "silent" and duration is None:
                duration = _DEFAULT_SILENCE_S
            if duration is not None and fault.kind in ("silent", "unplug", "baud"):
                self._events.append((start + round(duration * 1e9), True, fault))
        self._events.sort(key=lambda e: e[0])
        self._silent = False
        self._garbled = False
        self._tear_next = False
        self._burst = b""

    def _sensor(self, fault: Fault) -> int:
        return int(fault.arg) if fault.arg else self.model.sensor_count

    def _fire_due(self, now_ns: int) -> None:
        while self._events and self._events[0][0] <= now_ns:
            when, is_end, fault = self._events.pop(0)
            self.fired.append((fault.kind + (" end" if is_end else ""), when))
            kind = fault.kind
            if kind == "garbage":
                count = int(fault.arg) if fault.arg else _DEFAULT_GARBAGE_BYTES
                self._burst += bytes(self._random.randrange(256) for _ in range(count))
            elif kind == "torn":
                self._tear_next = True
            elif kind == "reset":
                self.model.power_cycle(when)
            elif kind == "unplug":
                self.model.connect_sensor(self._sensor(fault), is_end)
            elif kind == "silent":
                self._silent = not is_end
            else:  # baud: the unit's bytes and the host's no longer line up
                self._garbled = not is_end and int(fault.arg or _DEFAULT_OTHER_BAUD) != self.baud

    def receive(self, data: bytes, now_ns: int) -> None:
        self._fire_due(now_ns)
        self.model.receive(garble(data) if self._garbled else data, now_ns)

    def poll(self, now_ns: int) -> bytes:
        self._fire_due(now_ns)
        out = self.model.poll(now_ns)
        if self._silent:
            return b""
        if self._tear_next and len(out) >= 3:
            third = len(out) // 3
            out = out[:third] + out[2 * third + 1 :]  # one byte more than a third: never whole records
            self._tear_next = False
        if self._burst:
            out, self._burst = self._burst + out, b""
        return garble(out) if self._garbled else out

    def next_event_ns(self) -> int | None:
        times = [t for t in (self.model.next_event_ns(), self._events[0][0] if self._events else None) if t is not None]
        return min(times) if times else None


def with_faults(model: FaultableModel, fault_text: str | None, origin_ns: int) -> FaultableModel | FaultInjector:
    """``model`` wrapped in the faults ``fault_text`` names, or ``model`` itself when none."""
    faults = parse_faults(fault_text or "")
    return FaultInjector(model, faults, origin_ns) if faults else model


def started(model: FaultableModel, params: Mapping[str, str], clock: Clock) -> FaultableModel | FaultInjector:
    """``model`` moving from now, with the faults a ``sim://`` link's ``fault=`` names scheduled
    from now: what a simulator's ``start`` serves."""
    model.set_origin(clock.now_ns())
    return with_faults(model, params.get("fault"), clock.now_ns())

"""What every simulated serial tracker shares: its output line, cycle schedule and record log; no protocol.

``SerialLine`` is the unit-to-host direction: a model queues what the unit says with ``send``
and ``poll`` returns what has finished going out by a given time, at the pace the baud rate
allows (ten bits per byte, 8N1). Data records may be refused (``drop_late``) when the line is
more than one cycle behind, which is what a unit does with solutions its line cannot carry;
replies to commands always wait their turn. ``Cycles`` is the schedule a continuously reporting
unit samples on. ``LineUnit`` is the base of the family models: true poses on capd's simulated
motion turned into the unit's axes, commands fed to the family's ``_act`` (none while the unit
is deaf after a reset), records logged as sent or counted as dropped, sensors plugged in and
out by ``simulators.faults``. What a unit says, and when, stays in its family's model.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Generic, Protocol, TypeVar

from capd import quat
from capd.simulators.motion import Pose, true_pose

Position = tuple[float, float, float]
C = TypeVar("C")
C_co = TypeVar("C_co", covariant=True)
SENT_LOG_LENGTH = 100_000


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


class Cycles:
    """When a continuously reporting unit samples next, and how many cycles came before.

    Each cycle is one period after the last one's time, made whole by ``advance`` (``round``, or
    ``math.floor`` where a unit's period is truncated)."""

    def __init__(self, advance: Callable[[float], int] = round) -> None:
        self.next_ns: int | None = None
        self.index = 0
        self._advance = advance

    def start(self, now_ns: int) -> None:
        """Start sampling now, or keep the cycle already due if that is later."""
        self.next_ns = max(now_ns, self.next_ns or now_ns)

    def restart(self, now_ns: int) -> None:
        """Start sampling now, whatever cycle was due."""
        self.next_ns = now_ns

    def stop(self) -> None:
        self.next_ns = None

    def due(self, now_ns: int, cycle_ns: float) -> Iterator[int]:
        """The sampling time of every cycle due by ``now_ns``, in turn; ``index`` is the cycle's
        number while it is handled, and the schedule moves past it once it is."""
        while self.next_ns is not None and self.next_ns <= now_ns:
            sampled = self.next_ns
            yield sampled
            self.index += 1
            self.next_ns = self._advance(sampled + cycle_ns)


class CommandFeed(Protocol[C_co]):
    """A family's unit-side command decoder: host bytes in, commands out."""

    def feed(self, data: bytes) -> Sequence[C_co]: ...


def in_hemisphere(position: Position, toward: Position) -> Position:
    """``position`` as a unit whose hemisphere points ``toward`` reports it: a sensor behind the
    source reads mirrored through it."""
    if sum(p * h for p, h in zip(position, toward, strict=True)) < 0:
        return (-position[0], -position[1], -position[2])
    return position


@dataclass(kw_only=True)
class LineUnit(ABC, Generic[C]):
    """The half of a simulated serial tracker every family shares (a family model's base).

    A family's ``__post_init__`` calls ``_power_on`` with its command decoder, baud rate and
    sensor count; ``_act`` carries out one command and ``_cycle_due_ns`` says when its next
    continuous-mode cycle is due."""

    records_sent: int = 0
    cycles_dropped: int = 0
    sent: deque[tuple[int, int]] = field(default_factory=lambda: deque(maxlen=SENT_LOG_LENGTH))  # (sensor, sampled at)
    connected: set[int] = field(default_factory=set)
    _line: SerialLine = field(init=False)
    _commands: CommandFeed[C] = field(init=False)
    _origin_ns: int = 0
    _deaf_until_ns: int = 0

    @abstractmethod
    def _act(self, command: C, now_ns: int) -> None:
        """Carry out one command the host sent."""

    @abstractmethod
    def _cycle_due_ns(self) -> int | None:
        """When the next continuous-mode cycle is due, or None when the unit is not streaming."""

    def _power_on(self, commands: CommandFeed[C], baud: int, sensors: int) -> None:
        """Listen with ``commands``, talk on a line at ``baud``, sensors 1 to ``sensors`` plugged in."""
        self._commands = commands
        self._line = SerialLine(baud)
        self.connected = set(range(1, sensors + 1))

    # ------------------------------------------------------------------ what the unit reports

    def set_origin(self, t_ns: int) -> None:
        self._origin_ns = t_ns

    def pose_at(self, sensor: int, t_ns: int) -> Pose:
        """The true pose of ``sensor`` at monotonic time ``t_ns``, in capd's conventions."""
        return true_pose(sensor, (t_ns - self._origin_ns) / 1e9)

    def _device_pose(
        self, sensor: int, t_ns: int, units_per_metre: float, toward: Position | None = None
    ) -> tuple[Position, quat.Quaternion]:
        """The true pose in the unit's axes (X forward, Z down) and length unit, the position
        seen in the hemisphere ``toward`` when given."""
        pose = self.pose_at(sensor, t_ns)
        x, y, z = pose.position
        position = (x * units_per_metre, -y * units_per_metre, -z * units_per_metre)
        if toward is not None:
            position = in_hemisphere(position, toward)
        return position, quat.flip_y_z(pose.orientation)  # Z up -> Z down (its own inverse)

    # ---------------------------------------------------------------------------- commands

    def receive(self, data: bytes, now_ns: int) -> None:
        """Act on bytes the host sent (none while the unit is deaf)."""
        for command in self._commands.feed(data):
            if now_ns < self._deaf_until_ns:
                continue
            self._act(command, now_ns)

    def _deaf_for(self, now_ns: int, seconds: float) -> None:
        """Hear nothing from the host for ``seconds`` from ``now_ns`` (booting, resetting)."""
        self._deaf_until_ns = now_ns + round(seconds * 1e9)

    # ---------------------------------------------------------------------------- the line

    def _send_records(
        self,
        data: bytes,
        sensors: Sequence[int],
        sampled_ns: int,
        ready_ns: int | None = None,
        drop_late_ns: float | None = None,
    ) -> None:
        """Put the records of ``sensors`` sampled at ``sampled_ns`` on the line, ready then (or at
        ``ready_ns``), and log them; with ``drop_late_ns`` a cycle the line cannot carry in time
        is dropped and counted instead."""
        if self._line.send(data, sampled_ns if ready_ns is None else ready_ns, drop_late_ns):
            self.records_sent += len(sensors)
            self.sent.extend((sensor, sampled_ns) for sensor in sensors)
        else:
            self.cycles_dropped += 1

    def next_event_ns(self) -> int | None:
        """When ``poll`` next has something to give, or None when idle."""
        due = [t for t in (self._line.next_event_ns(), self._cycle_due_ns()) if t is not None]
        return min(due) if due else None

    # ------------------------------------------------------------------------------ faults

    def connect_sensor(self, sensor: int, connected: bool) -> None:
        """Plug a sensor in or out (``simulators.faults``): it reports or falls silent."""
        (self.connected.add if connected else self.connected.discard)(sensor)

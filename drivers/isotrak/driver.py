"""The Isotrak II driver: configures the unit and turns its binary records into samples; opens nothing.

Records arrive as counts in the unit's axes (Z down); samples leave in capd's (metres, Z up,
scalar-last quaternions). The Isotrak has no frame counter or clock of its own, so a record
equal to the station's last one counts as a duplicate (a unit polled faster than it samples).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

from capd.clock import Clock
from capd.drivers.axes import position_z_up, rotation_z_up
from capd.drivers.fastrak import protocol as ft
from capd.drivers.isotrak import protocol as ip
from capd.drivers.lifecycle import DeviceIO, DeviceStatus, Driver, DuplicateCounter, Family, PollPacer, feed_counted
from capd.drivers.links import SerialSettings
from capd.errors import DeviceError, Problem
from capd.frame import Reading, Sample


@dataclass(frozen=True)
class IsotrakOptions:
    """The ``[[device]]`` keys of an Isotrak II (beside ``name``, ``driver`` and ``link``)."""

    stations: list[int] = field(default_factory=lambda: [1, 2])
    mode: Literal["continuous", "polled"] = "continuous"
    poll_hz: float = 30.0
    hemisphere: list[float] = field(default_factory=lambda: [1.0, 0.0, 0.0])
    init: list[str] = field(default_factory=list)  # extra commands after set-up, e.g. "b1" boresight
    watchdog_s: float = 0.5
    answer_timeout_s: float = 1.0
    reset_wait_s: float = 5.0  # after ^Y, when a unit stops answering twice in a row

    def check(self) -> list[Problem]:
        problems = []
        if not self.stations or any(not 1 <= s <= ip.MAX_STATIONS for s in self.stations):
            problems.append(Problem("stations", f"stations must be 1-{ip.MAX_STATIONS}, got {self.stations}"))
        if len(set(self.stations)) != len(self.stations):
            problems.append(Problem("stations", "a station is listed twice"))
        if len(self.hemisphere) != 3:
            problems.append(Problem("hemisphere", "expected three numbers (a vector toward the hemisphere)"))
        if self.poll_hz <= 0 or self.watchdog_s <= 0 or self.answer_timeout_s <= 0:
            problems.append(Problem("poll_hz", "poll_hz, watchdog_s and answer_timeout_s must be positive"))
        return problems


class IsotrakDriver(Driver):
    family = "isotrak"
    display_name = "Polhemus Isotrak II"

    def __init__(self, name: str, options: IsotrakOptions, clock: Clock) -> None:
        super().__init__(name, clock)
        self.options = options
        self.decoder = ip.RecordDecoder()
        self._duplicates = DuplicateCounter()
        self._failed_attempts = 0
        self._pacer = PollPacer(options.poll_hz)

    @property
    def channels(self) -> list[int]:
        return list(self.options.stations)

    @property
    def watchdog_s(self) -> float:
        return self.options.watchdog_s

    def _send(self, io: DeviceIO, command: ft.Command) -> None:
        io.write(ft.encode_command(command))

    def _status(self, io: DeviceIO) -> ip.StatusRecord | None:
        self._send(io, ft.Command("S"))
        reply = io.expect(self.decoder, lambda r: isinstance(r, ip.StatusRecord), self.options.answer_timeout_s)
        return reply if isinstance(reply, ip.StatusRecord) else None

    def configure(self, io: DeviceIO, status: DeviceStatus) -> None:
        options = self.options
        if self._failed_attempts >= 2:
            io.write(ip.REINITIALIZE.encode())  # VRPN's escalation for a unit that ignores us
            io.wait(options.reset_wait_s)
        io.write(b"\rc")  # end any half-sent command, then stop continuous output
        heard = io.drain(0.1)
        io.link.discard_input()
        self.decoder.reset()
        start_garbage = self.decoder.garbage_bytes
        first = self._status(io)
        status.garbage_bytes += self.decoder.garbage_bytes - start_garbage
        if first is None:
            self._failed_attempts += 1
            # Bytes without a valid answer are what a unit at another baud rate sends.
            garbage = bool(heard) or self.decoder.garbage_bytes > start_garbage
            raise DeviceError(self.silence_message(io.link, options.answer_timeout_s, garbage))
        status.model = f"Isotrak II {first.version}".strip()
        self._send(io, ft.Command("f"))
        self._send(io, ft.Command("u"))
        self._send(io, ft.Command("O", ip.BINARY_OUTPUT_LIST))
        hemisphere = tuple(f"{v:g}" for v in options.hemisphere)
        for station in options.stations:
            self._send(io, ft.Command("H", (str(station), *hemisphere)))
        for text in options.init:
            io.write(text.encode("ascii") + (b"" if text in ft.SINGLE_CHAR_COMMANDS else b"\r"))
        readback = self._status(io)
        if readback is None or not readback.binary:
            self._failed_attempts += 1
            raise DeviceError(f"{self.display_name} on {io.link.description} did not switch to binary output")
        self._failed_attempts = 0
        self._duplicates.clear()
        if options.mode == "continuous":
            self._send(io, ft.Command("C"))
        self._pacer.restart(self.clock.now_ns())

    def poll(self, io: DeviceIO, now_ns: int) -> None:
        if self.options.mode == "polled" and self._pacer.due(now_ns):
            self._send(io, ft.Command("P"))

    def decode(self, data: bytes, t_host_ns: int, status: DeviceStatus) -> Sequence[Reading]:
        samples: list[Sample] = []
        for record in feed_counted(self.decoder, data, status):
            if isinstance(record, ip.PoseRecord):
                samples.append(self._sample(record, t_host_ns, status))
        return samples

    def _sample(self, record: ip.PoseRecord, t_host_ns: int, status: DeviceStatus) -> Sample:
        self._duplicates.check(record.station, record, status)
        orientation = rotation_z_up(ip.scaled_quaternion(record))
        return Sample(
            device=self.name,
            channel=record.station,
            t_host_ns=t_host_ns,
            position=position_z_up(ip.scaled_position(record), 1.0),
            orientation=orientation,
            valid=orientation is not None,
        )


def _build(name: str, options: IsotrakOptions, clock: Clock) -> IsotrakDriver:
    return IsotrakDriver(name, options, clock)


FAMILY = Family(
    name="isotrak",
    options=IsotrakOptions,
    serial_defaults=SerialSettings(baud=9600),
    build=_build,
    description="Polhemus Isotrak II (and 3SPACE binary), RS-232; factory rate assumed 9600 baud",
)

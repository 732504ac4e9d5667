"""The FASTRAK driver: configures the unit and turns its records into samples; opens nothing.

It is handed a link and a clock by ``DeviceRunner``, which runs the shared lifecycle. Records
arrive in the unit's units (inches or cm) and axes (X forward, Z down); samples leave in capd's
(metres, Z up, scalar-last quaternions). ``ThreeSpaceDriver`` holds what the Isotrak II driver
shares with this one: the FASTRAK-style commands of set-up and streaming.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, Literal, Protocol, TypeVar

from capd.clock import Clock
from capd.drivers.axes import position_z_up, rotation_z_up
from capd.drivers.fastrak import protocol as ft
from capd.drivers.lifecycle import (
    DeviceIO,
    DeviceStatus,
    Driver,
    DuplicateCounter,
    Family,
    LineLoad,
    PollPacer,
    feed_counted,
)
from capd.drivers.links import Link
from capd.drivers.option_checks import channel_list_problems, hemisphere_problems, timing_problems
from capd.drivers.probing import ProbeResult, ask
from capd.drivers.wire import DecoderBase
from capd.errors import DeviceError, Problem
from capd.frame import Reading, Sample

METRES_PER_UNIT = {"inches": 0.0254, "cm": 0.01}
RECEIVERS = 4  # a FASTRAK's receiver ports (the protocol module reads more, as IS-900-style units send)
# Station 1's list gives position, quaternion and CR LF: the CR LF is a two-byte end-of-record
# check that resync relies on (VRPN ends its list with a space instead, one byte).
CAPD_OUTPUT_LIST = (ft.ITEM_POSITION, ft.ITEM_QUATERNION, ft.ITEM_CRLF)


@dataclass(frozen=True)
class FastrakOptions:
    """The ``[[device]]`` keys of a FASTRAK (beside ``name``, ``driver`` and ``link``)."""

    stations: list[int] = field(default_factory=lambda: [1, 2, 3, 4])
    units: Literal["cm", "inches"] = "cm"
    record_format: Literal["binary", "ascii"] = "binary"
    mode: Literal["continuous", "polled"] = "continuous"
    poll_hz: float = 120.0
    hemisphere: list[float] = field(default_factory=lambda: [1.0, 0.0, 0.0])
    init: list[str] = field(default_factory=list)  # extra commands after set-up, e.g. "b1" boresight
    watchdog_s: float = 0.5
    answer_timeout_s: float = 1.0
    reset_wait_s: float = 10.0  # after ^Y, when a unit stops answering twice in a row

    def check(self) -> list[Problem]:
        return [
            *channel_list_problems("stations", self.stations, RECEIVERS),
            *hemisphere_problems(self.hemisphere),
            *timing_problems(self.poll_hz, self.watchdog_s, self.answer_timeout_s),
        ]


class ThreeSpaceOptions(Protocol):
    """The options every FASTRAK-style driver reads."""

    @property
    def stations(self) -> list[int]: ...
    @property
    def mode(self) -> Literal["continuous", "polled"]: ...
    @property
    def poll_hz(self) -> float: ...
    @property
    def hemisphere(self) -> list[float]: ...
    @property
    def init(self) -> list[str]: ...
    @property
    def watchdog_s(self) -> float: ...
    @property
    def answer_timeout_s(self) -> float: ...
    @property
    def reset_wait_s(self) -> float: ...


OptionsT = TypeVar("OptionsT", bound=ThreeSpaceOptions)


class ThreeSpaceDriver(Driver, Generic[OptionsT]):
    """What the drivers of FASTRAK-style units (the FASTRAK, the Isotrak II) share: ``ft``
    commands, stopping and flushing the unit (reinitialising one that ignored two rounds), a
    hemisphere per station, the user's extra commands, and streaming continuously or polled."""

    decoder: DecoderBase[Any]

    def __init__(self, name: str, options: OptionsT, clock: Clock) -> None:
        super().__init__(name, clock)
        self.options = options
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

    def _stop_and_flush(self, io: DeviceIO) -> bytes:
        """Stop the unit's output and drop what it had sent; what arrived meanwhile."""
        if self._failed_attempts >= 2:
            # VRPN's escalation: a unit that ignored two rounds gets reinitialised.
            io.write(ft.REINITIALIZE.encode())
            io.wait(self.options.reset_wait_s)
        io.write(b"\rc")  # end any half-sent command, then stop continuous output
        heard = io.drain(0.1)
        io.link.discard_input()
        self.decoder.reset()
        return heard

    def _hemisphere_command(self, station: int) -> ft.Command:
        return ft.Command("H", (ft.station_char(station), *(f"{v:g}" for v in self.options.hemisphere)))

    def _send_init(self, io: DeviceIO) -> None:
        for text in self.options.init:
            io.write(text.encode("ascii") + (b"" if text in ft.SINGLE_CHAR_COMMANDS else b"\r"))

    def _start_stream(self, io: DeviceIO) -> None:
        """Set-up done: start continuous output (or the poll clock) from a clean slate."""
        self._failed_attempts = 0
        self._duplicates.clear()
        if self.options.mode == "continuous":
            self._send(io, ft.Command("C"))
        self._pacer.restart(self.clock.now_ns())

    @property
    def polled(self) -> bool:
        return self.options.mode == "polled"

    def poll(self, io: DeviceIO, now_ns: int) -> None:
        if self.options.mode == "polled" and self._pacer.due(now_ns):
            self._send(io, ft.Command("P"))


class FastrakDriver(ThreeSpaceDriver[FastrakOptions]):
    family = "fastrak"
    decoder: ft.RecordDecoder

    def __init__(self, name: str, options: FastrakOptions, clock: Clock) -> None:
        super().__init__(name, options, clock)
        self.format = ft.RecordFormat(options.record_format == "binary", CAPD_OUTPUT_LIST)
        self.decoder = ft.RecordDecoder()
        self._scale = METRES_PER_UNIT[options.units]

    def configure(self, io: DeviceIO, status: DeviceStatus) -> None:
        self._stop_and_flush(io)
        self.decoder.set_format(ft.RecordFormat())
        start_garbage = self.decoder.garbage_bytes
        self._send(io, ft.Command("S"))
        reply = io.expect(self.decoder, lambda r: isinstance(r, ft.StatusRecord), self.options.answer_timeout_s)
        status.garbage_bytes += self.decoder.garbage_bytes - start_garbage
        if not isinstance(reply, ft.StatusRecord):
            self._failed_attempts += 1
            garbage = self.decoder.garbage_bytes > start_garbage
            raise DeviceError(self.silence_message(io.link, self.options.answer_timeout_s, garbage))
        status.model = reply.system_id.strip() or "FASTRAK"
        options = self.options
        self._send(io, ft.Command("f" if self.format.binary else "F"))
        self._send(io, ft.Command("u" if options.units == "cm" else "U"))
        for station in options.stations:
            self._send(io, ft.station_on_command(station, True))
            self._send(io, ft.output_list_command(station, CAPD_OUTPUT_LIST))
            self._send(io, self._hemisphere_command(station))
        self._send_init(io)
        first = options.stations[0]
        self._send(io, ft.Command("O", (ft.station_char(first),)))
        readback = io.expect(
            self.decoder, lambda r: isinstance(r, ft.OutputListRecord | ft.ErrorRecord), self.options.answer_timeout_s
        )
        if isinstance(readback, ft.ErrorRecord):
            raise DeviceError(f"FASTRAK on {io.link.description}: {ft.refusal_words(readback)}")
        if not isinstance(readback, ft.OutputListRecord) or readback.items != CAPD_OUTPUT_LIST:
            self._failed_attempts += 1
            said = f"answered {readback.items}" if isinstance(readback, ft.OutputListRecord) else "did not answer"
            raise DeviceError(
                f"FASTRAK on {io.link.description} {said} when asked for the output list capd set: "
                "is another program configuring it?"
            )
        self.decoder.set_format(self.format)
        self._start_stream(io)

    def decode(self, data: bytes, t_host_ns: int, status: DeviceStatus) -> Sequence[Reading]:
        samples: list[Sample] = []
        for record in feed_counted(self.decoder, data, status):
            if isinstance(record, ft.PoseRecord):
                samples.append(self._sample(record, t_host_ns, status))
            elif isinstance(record, ft.ErrorRecord):
                status.last_error = ft.refusal_words(record)
        return samples

    def _sample(self, record: ft.PoseRecord, t_host_ns: int, status: DeviceStatus) -> Sample:
        # On the frame path for every record a unit sends: positional arguments.
        station, position = record.station, record.position
        self._duplicates.check(station, record, status)
        if record.error != " ":
            status.device_errors += 1
        return Sample(
            self.name,
            station,
            t_host_ns,
            position_z_up(position, self._scale),
            rotation_z_up(record.quaternion, record.euler),
            None,
            None,
            position is not None,
        )


POLHEMUS_STATUS = b"\rS"  # CR first ends whatever an earlier question left half-typed


def probe(link: Link, baud: int, seconds: float, retry: bool) -> ProbeResult | None:
    """Ask for the ``S`` status record, which changes nothing on the unit."""
    for record in ft.RecordDecoder().feed(ask(link, POLHEMUS_STATUS, seconds)):
        if isinstance(record, ft.StatusRecord):
            return ProbeResult("fastrak", baud, f"{record.system_id.strip()}, version {record.version.strip()}")
    return None


CYCLE_HZ = 120.0  # one station per cycle, in a fixed order (FT-MAN p.33, E-2)


def nominal_rate_hz(options: FastrakOptions) -> float:
    """The 120 Hz cycle shared by the stations: 30 Hz frames with four."""
    return CYCLE_HZ / max(len(options.stations), 1)


def line_load(options: FastrakOptions) -> LineLoad:
    """A record per station a frame, in the list capd sets and the record format the options choose."""
    binary = options.record_format == "binary"
    record = ft.RecordFormat(binary, CAPD_OUTPUT_LIST)
    return LineLoad(len(options.stations), record.length, "stations", "" if binary else 'record_format = "binary"')


FAMILY = Family(
    name="fastrak",
    options=FastrakOptions,
    serial_defaults=ft.SERIAL_DEFAULTS,
    build=FastrakDriver,
    description="Polhemus FASTRAK (and InterSense Fastrak-compatible units), RS-232",
    simulator="capd.simulators.fastrak",
    probe=probe,
    probe_rank=20,
    test_setups=(({}, {}), ({"stations": "2"}, {"stations": [1, 2], "record_format": "ascii", "units": "inches"})),
    nominal_rate_hz=nominal_rate_hz,
    line_load=line_load,
)

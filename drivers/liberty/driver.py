"""The Liberty and Patriot drivers: configure the unit, turn its frames into samples; open nothing.

One driver class serves both families (and the USB HS models, whose bulk endpoints carry the
same bytes through a ``usb://`` link). Frames arrive in the unit's units (inches or cm) and axes
(Z down); samples leave in capd's (metres, Z up, scalar-last quaternions), with the unit's frame
counter as ``device_seq`` and its millisecond timestamp as ``t_device_ns``. A frame that repeats
the station's last frame count is a duplicate (the unit was asked faster than it samples); a gap
in the count is cycles the unit dropped because its line could not carry them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar, Literal, TypeGuard

import numpy as np

from capd.clock import Clock
from capd.drivers.axes import position_z_up, rotation_z_up
from capd.drivers.liberty import protocol as lp
from capd.drivers.lifecycle import DeviceIO, DeviceStatus, Driver, Family, LineLoad, PollPacer, UsbId, feed_counted
from capd.drivers.links import Link
from capd.drivers.option_checks import channel_list_problems, hemisphere_problems, timing_problems
from capd.drivers.probing import ProbeResult, ask
from capd.errors import DeviceError, Problem
from capd.frame import Reading, Sample, SampleBlock

METRES_PER_UNIT = {"inches": 0.0254, "cm": 0.01}
ORIENTATION_ITEMS = {"quaternion": lp.ITEM_QUATERNION, "euler": lp.ITEM_EULER}


def output_list(orientation: str) -> tuple[int, ...]:
    """capd's list: position, orientation, timestamp, frame count, and a space as the end check."""
    return (lp.ITEM_POSITION, ORIENTATION_ITEMS[orientation], lp.ITEM_TIMESTAMP, lp.ITEM_FRAME_COUNT, lp.ITEM_SPACE)


@dataclass(frozen=True)
class LibertyOptions:
    """The ``[[device]]`` keys of a Liberty (beside ``name``, ``driver`` and ``link``)."""

    sensors: list[int] = field(default_factory=lambda: [1, 2, 3, 4])
    units: Literal["cm", "inches"] = "cm"
    orientation: Literal["quaternion", "euler"] = "quaternion"
    mode: Literal["continuous", "polled"] = "continuous"
    poll_hz: float = 60.0
    hemisphere: list[float] = field(default_factory=lambda: [1.0, 0.0, 0.0])
    init: list[str] = field(default_factory=list)  # extra commands after set-up, e.g. "B1,0,0,0" boresight
    watchdog_s: float = 0.5
    answer_timeout_s: float = 1.0
    reset_wait_s: float = 5.0  # after ^Y, when a unit stops answering twice in a row

    max_sensors: ClassVar[int] = lp.MAX_STATIONS

    def check(self) -> list[Problem]:
        return [
            *channel_list_problems("sensors", self.sensors, self.max_sensors),
            *hemisphere_problems(self.hemisphere),
            *timing_problems(self.poll_hz, self.watchdog_s, self.answer_timeout_s),
        ]


@dataclass(frozen=True)
class PatriotOptions(LibertyOptions):
    """The ``[[device]]`` keys of a Patriot: a Liberty's, with two sensors."""

    sensors: list[int] = field(default_factory=lambda: [1, 2])

    max_sensors: ClassVar[int] = 2


def _is_refusal(record: lp.Decoded) -> TypeGuard[lp.ReplyRecord]:
    return isinstance(record, lp.ReplyRecord) and record.error not in lp.NO_ERROR


_NO_ERROR = np.zeros(256, dtype=bool)
_NO_ERROR[list(lp.NO_ERROR)] = True


class LibertyDriver(Driver):
    family = "liberty"
    display_name = "Polhemus Liberty"

    def __init__(self, name: str, options: LibertyOptions, clock: Clock) -> None:
        super().__init__(name, clock)
        self.options = options
        self.items = output_list(options.orientation)
        self.decoder = lp.RecordDecoder()
        # Set by a reader whose assembler takes arrays: while streaming quaternions, a read of
        # several frames becomes one SampleBlock, with no Python object per record.
        self.bursts = False
        self._scale = METRES_PER_UNIT[options.units]
        self._z_up = np.array([self._scale, -self._scale, -self._scale])
        self._last_count: dict[int, int] = {}
        self._failed_attempts = 0
        self._pacer = PollPacer(options.poll_hz)

    @property
    def channels(self) -> list[int]:
        return list(self.options.sensors)

    @property
    def watchdog_s(self) -> float:
        return self.options.watchdog_s

    def _send(self, io: DeviceIO, command: lp.Command) -> None:
        io.write(lp.encode_command(command))

    def _ask(
        self, io: DeviceIO, command: lp.Command, kind: type[lp.IdentityRecord | lp.StationMapRecord]
    ) -> lp.Decoded | None:
        """Send ``command`` and wait for a ``kind`` record, or a refusal (raised)."""
        self._send(io, command)
        reply = io.expect(self.decoder, lambda r: isinstance(r, kind) or _is_refusal(r), self.options.answer_timeout_s)
        if isinstance(reply, lp.ReplyRecord):
            raise DeviceError(f"{self.display_name} on {io.link.description}: {refusal_words(reply)}")
        return reply

    def configure(self, io: DeviceIO, status: DeviceStatus) -> None:
        options = self.options
        if self._failed_attempts >= 2:
            self._send(io, lp.Command(lp.REINITIALIZE))  # VRPN's escalation for a unit that ignores us
            io.wait(options.reset_wait_s)
        io.write(b"\rP\r")  # end any half-sent command; P stops continuous output
        heard = io.drain(0.1)
        io.link.discard_input()
        self.decoder.reset()
        self.decoder.bursts = False  # the set-up reads its answers one record at a time
        self.decoder.set_output_list(lp.DEFAULT_OUTPUT_LIST)
        start_garbage = self.decoder.garbage_bytes
        self._send(io, lp.Command("F", ("1",)))
        identity = self._ask(io, lp.Command(lp.WHOAMI), lp.IdentityRecord)
        status.garbage_bytes += self.decoder.garbage_bytes - start_garbage
        if not isinstance(identity, lp.IdentityRecord):
            self._failed_attempts += 1
            # Bytes without a valid answer are what a unit at another baud rate sends.
            garbage = bool(heard) or self.decoder.garbage_bytes > start_garbage
            raise DeviceError(self.silence_message(io.link, options.answer_timeout_s, garbage))
        status.model = identity.banner.strip() or lp.MODEL_OF_PREAMBLE.get(identity.preamble, self.family)
        station_map = self._ask(io, lp.Command(lp.STATION_MAP, ("0",)), lp.StationMapRecord)
        if not isinstance(station_map, lp.StationMapRecord):
            self._failed_attempts += 1
            raise DeviceError(
                f"{self.display_name} on {io.link.description} sent no station map when asked: is it still "
                "starting up (wait for its ready message), or is another program talking to it?"
            )
        missing = [s for s in options.sensors if s not in station_map.stations]
        status.extra["sensors_missing"] = missing
        if len(missing) == len(options.sensors):
            raise DeviceError(
                f"{self.display_name} on {io.link.description} detects none of sensors {options.sensors} "
                f"(it detects {station_map.stations or 'none'}): plug the sensors in, or list the ones it detects "
                "in sensors"
            )
        self._send(io, lp.Command("U", ("1" if options.units == "cm" else "0",)))
        self._send(io, lp.output_list_command(None, self.items))
        x, y, z = options.hemisphere
        self._send(io, lp.hemisphere_command(None, (x, y, z)))
        for text in options.init:
            io.write(text.encode("ascii") + b"\r")
        self._send(io, lp.Command("Q", ("0",)))
        self.decoder.set_output_list(self.items)
        self._check_every_station_answers(io, [s for s in options.sensors if s not in missing])
        self._failed_attempts = 0
        self._last_count.clear()
        if options.mode == "continuous":
            self._send(io, lp.Command("C"))
        self._pacer.restart(self.clock.now_ns())
        self.decoder.bursts = self.bursts and options.orientation == "quaternion"

    def _check_every_station_answers(self, io: DeviceIO, stations: list[int]) -> None:
        """One ``P``: every station must answer in the new output list (or the unit refused it)."""
        waiting = set(stations)
        refusal: list[lp.ReplyRecord] = []

        def answered(record: lp.Decoded) -> bool:
            if _is_refusal(record):
                refusal.append(record)
                return True
            if isinstance(record, lp.PnoRecord):
                waiting.discard(record.station)
            return not waiting

        self._send(io, lp.Command("P"))
        io.expect(self.decoder, answered, self.options.answer_timeout_s)
        if refusal:
            raise DeviceError(f"{self.display_name} on {io.link.description}: {refusal_words(refusal[0])}")
        if waiting:
            self._failed_attempts += 1
            raise DeviceError(
                f"{self.display_name} on {io.link.description}: sensors {sorted(waiting)} did not answer "
                "in the output list capd set: is another program configuring the unit?"
            )

    @property
    def polled(self) -> bool:
        return self.options.mode == "polled"

    def poll(self, io: DeviceIO, now_ns: int) -> None:
        if self.options.mode == "polled" and self._pacer.due(now_ns):
            self._send(io, lp.Command("P"))

    def decode(self, data: bytes, t_host_ns: int, status: DeviceStatus) -> Sequence[Reading]:
        samples: list[Reading] = []
        for record in feed_counted(self.decoder, data, status):
            if isinstance(record, lp.PnoRecord):
                samples.append(self._sample(record, t_host_ns, status))
            elif isinstance(record, lp.PnoBlock):
                samples.append(self._block(record, t_host_ns, status))
            elif _is_refusal(record):
                status.last_error = refusal_words(record)
        return samples

    def _block(self, block: lp.PnoBlock, t_host_ns: int, status: DeviceStatus) -> SampleBlock:
        """A run of quaternion frames as one block of samples: the arithmetic of ``_sample`` on
        arrays."""
        rows = block.rows
        extra = len(rows) - 1
        status.records += extra  # counted as one record by feed_counted, and one reading by the runner
        status.samples += extra
        stations = rows["station"].astype(np.int64)
        counts = rows["frame_count"].astype(np.int64)
        for station, count in zip(stations.tolist(), counts.tolist(), strict=True):
            self._count_frame(station, count, status)
        valid = _NO_ERROR[rows["error"]]
        errors = len(valid) - int(np.count_nonzero(valid))
        status.device_errors += errors
        wxyz = rows["quaternion"].astype(np.float64)
        norm = np.sqrt(np.einsum("ij,ij->i", wxyz, wxyz))
        stated = norm > 0.0
        rotations = np.empty((len(rows), 4))
        np.divide(wxyz[:, [1, 2, 3, 0]], norm[:, None], out=rotations, where=stated[:, None])
        rotations[:, 1:3] *= -1.0  # Z down to Z up: a half-turn about X
        if not stated.all():
            rotations[~stated] = (0.0, 0.0, 0.0, 1.0)
        return SampleBlock(
            device=self.name,
            t_host_ns=t_host_ns,
            channels=stations,
            positions=rows["position"] * self._z_up,
            rotations=rotations,
            valid=valid,
            t_device_ns=rows["timestamp_ms"].astype(np.int64) * 1_000_000,
            device_seq=counts,
        )

    def _count_frame(self, station: int, count: int, status: DeviceStatus) -> None:
        last = self._last_count.get(station)
        if last is not None:
            if count == last:
                status.duplicates += 1
            elif count > last + 1:
                status.extra["frames_skipped"] = status.extra.get("frames_skipped", 0) + count - last - 1
        self._last_count[station] = count

    def _sample(self, record: lp.PnoRecord, t_host_ns: int, status: DeviceStatus) -> Sample:
        # On the frame path for every record a unit sends: locals, positional arguments.
        station, count, error, position, stamp = (
            record.station,
            record.frame_count,
            record.error,
            record.position,
            record.timestamp_ms,
        )
        if count is not None:
            self._count_frame(station, count, status)
        clean = error in lp.NO_ERROR
        if not clean:
            status.device_errors += 1
        return Sample(
            self.name,
            station,
            t_host_ns,
            position_z_up(position, self._scale),
            rotation_z_up(record.quaternion, record.euler),
            None if stamp is None else stamp * 1_000_000,
            count,
            position is not None and clean,
        )


class PatriotDriver(LibertyDriver):
    family = "patriot"
    display_name = "Polhemus Patriot"


def refusal_words(reply: lp.ReplyRecord) -> str:
    """A refused command as a sentence saying what to do about it."""
    said = f" ({reply.message})" if reply.message else ""
    if reply.error == lp.ERROR_INVALID_STATION and reply.station:
        return f"sensor {reply.station} is not connected on the unit{said}: connect a sensor or remove it from sensors"
    if reply.error == lp.ERROR_INVALID_PARAMETER:
        return f"the unit refused {chr(reply.command)!r}{said}: check its values against the manual"
    return f"the unit refused {chr(reply.command)!r}{said}: remove it from init, or check it against the manual"


LIBERTY_WHOAMI = b"\r" + lp.encode_command(lp.Command(lp.WHOAMI))
LIBERTY_WORDS = ("liberty", "patriot", "latus")


def probe(link: Link, baud: int, seconds: float, retry: bool) -> ProbeResult | None:
    """WhoAmI (``^V``), which changes nothing; the answer says Liberty, Patriot or Latus."""
    answer = ask(link, LIBERTY_WHOAMI, seconds)
    for record in lp.RecordDecoder().feed(answer):
        if isinstance(record, lp.IdentityRecord):
            family = lp.MODEL_OF_PREAMBLE.get(record.preamble, "liberty")
            return ProbeResult(family, baud, f"{record.banner.strip()} ({record.max_sensors} sensors)")
    text = answer.decode("ascii", "replace")  # in ASCII mode (F0) WhoAmI is plain text
    for word in LIBERTY_WORDS:
        if word in text.lower():
            line = next(line for line in text.splitlines() if word in line.lower())
            return ProbeResult(word, baud, line.strip())
    return None


def _usb_ids(model: str) -> tuple[UsbId, ...]:
    ready = [UsbId(lp.USB_VENDOR, p, m, "Polhemus") for p, m in lp.USB_PRODUCTS.items() if m.startswith(model)]
    waiting = [
        UsbId(lp.USB_VENDOR, p, m, "Polhemus", needs_firmware=True)
        for p, m in lp.USB_NEEDS_FIRMWARE.items()
        if m.startswith(model)
    ]
    return (*ready, *waiting)


def line_load(options: LibertyOptions) -> LineLoad:
    """A binary frame per sensor a cycle: the header, then the items of capd's output list."""
    record = lp.HEADER_LENGTH + sum(lp.item_size(item) for item in output_list(options.orientation))
    shorter = 'orientation = "euler"' if options.orientation == "quaternion" else ""
    return LineLoad(len(options.sensors), record, "sensors", shorter)


# Every sensor at once, each cycle (PDI's frame-rate enum; the Patriot's 60 Hz is unverified).
LIBERTY_RATE_HZ, PATRIOT_RATE_HZ = 240.0, 60.0

LIBERTY = Family(
    name="liberty",
    options=LibertyOptions,
    serial_defaults=lp.SERIAL_DEFAULTS,
    build=LibertyDriver,
    description="Polhemus Liberty (RS-232, or USB through usb://0F44:FF20?ep_in=0x88&ep_out=0x04)",
    simulator="capd.simulators.liberty",
    usb_ids=_usb_ids("Liberty"),
    probe=probe,  # answers for the Patriot too
    probe_rank=40,
    test_setups=(({}, {}), ({"sensors": "2"}, {"sensors": [1, 2], "orientation": "euler"})),
    nominal_rate_hz=lambda options: LIBERTY_RATE_HZ,
    line_load=line_load,  # on RS-232; a usb:// link carries any rate
)
PATRIOT = Family(
    name="patriot",
    options=PatriotOptions,
    serial_defaults=lp.SERIAL_DEFAULTS,
    build=PatriotDriver,
    description="Polhemus Patriot (RS-232, or USB through usb://0F44:EF20?ep_in=0x88&ep_out=0x04)",
    simulator="capd.simulators.patriot",
    usb_ids=_usb_ids("Patriot"),
    nominal_rate_hz=lambda options: PATRIOT_RATE_HZ,
    line_load=line_load,
)
FAMILY = LIBERTY

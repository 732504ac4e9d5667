"""The Flock of Birds driver: configures a standalone bird or a flock, turns records into samples.

It opens nothing: ``DeviceRunner`` hands it a link and a clock. One bird is a standalone unit;
several are a flock on the Fast Bird Bus, auto-configured, in group mode (each record carries
its bird's address), with the RS-232 port on the master at address 1. The reset line (RTS) is
not driven: capd starts from ``POINT``, which also stops a stream, and keeps the unit's pauses
around auto-configuration. Records arrive in inches and degrees in the Flock's axes (X forward,
Y right, Z down); samples leave in capd's (metres, Z up, scalar-last quaternions). The Flock has
no frame counter, so a record equal to the bird's last one counts as a duplicate.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

from capd.clock import Clock
from capd.drivers.axes import position_z_up, rotation_z_up
from capd.drivers.flock import protocol as fp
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
from capd.drivers.option_checks import timing_problems
from capd.drivers.probing import ProbeResult, ask
from capd.errors import DeviceError, Problem
from capd.frame import Reading, Sample

log = logging.getLogger("capd.device")

METRES_PER_INCH = 0.0254
FORMATS = {
    "position/angles": fp.FORMAT_POSITION_ANGLES,
    "position/quaternion": fp.FORMAT_POSITION_QUATERNION,
    "position/matrix": fp.FORMAT_POSITION_MATRIX,
}


@dataclass(frozen=True)
class FlockOptions:
    """The ``[[device]]`` keys of a Flock of Birds (beside ``name``, ``driver`` and ``link``)."""

    birds: int = 1  # 1: a standalone unit; more: a flock on the FBB, addresses 1..birds
    record_format: Literal["position/angles", "position/quaternion", "position/matrix"] = "position/quaternion"
    hemisphere: Literal["forward", "aft", "right", "left", "lower", "upper"] = "forward"
    range_in: Literal[36, 72] = 36
    buttons: bool = False
    mode: Literal["continuous", "polled"] = "continuous"
    poll_hz: float = 50.0
    init: list[str] = field(default_factory=list)  # extra commands as hex bytes, e.g. "F1 4C 0C 00"
    watchdog_s: float = 0.5
    answer_timeout_s: float = 1.0
    autoconfig_wait_s: float = fp.AUTOCONFIG_WAIT_S  # before and after; the unit needs at least 0.3 s

    def check(self) -> list[Problem]:
        problems = []
        if not 1 <= self.birds <= 14:
            problems.append(Problem("birds", f"birds must be 1-14 (normal addressing), got {self.birds}"))
        problems += timing_problems(self.poll_hz, self.watchdog_s, self.answer_timeout_s)
        if self.autoconfig_wait_s < fp.AUTOCONFIG_WAIT_S:
            problems.append(Problem("autoconfig_wait_s", f"the unit needs at least {fp.AUTOCONFIG_WAIT_S} s"))
        for i, text in enumerate(self.init):
            try:
                bytes.fromhex(text)
            except ValueError:
                problems.append(Problem(f"init[{i}]", f"expected hex bytes such as 'F1 4C 0C 00', got {text!r}"))
        return problems


class FlockDriver(Driver):
    family = "flock"
    display_name = "Flock of Birds"

    def __init__(self, name: str, options: FlockOptions, clock: Clock) -> None:
        super().__init__(name, clock)
        self.options = options
        self.format = FORMATS[options.record_format]
        self.group_mode = options.birds > 1
        self.decoder = fp.RecordDecoder(self.format, button_mode=options.buttons, group_mode=self.group_mode)
        self._duplicates = DuplicateCounter()
        self._pacer = PollPacer(options.poll_hz)
        self._awaiting: set[int] = set()

    @property
    def channels(self) -> list[int]:
        return list(range(1, self.options.birds + 1))

    @property
    def watchdog_s(self) -> float:
        return self.options.watchdog_s

    @property
    def _addresses(self) -> list[int | None]:
        """Where per-bird commands go: each bird's FBB address, or the standalone unit itself."""
        return list(range(1, self.options.birds + 1)) if self.group_mode else [None]

    def _send(self, io: DeviceIO, command: fp.Command) -> None:
        io.write(fp.encode_command(command))

    def _read_exact(self, io: DeviceIO, count: int) -> bytes:
        """Up to ``count`` bytes arriving within the answer timeout (fewer on timeout)."""
        deadline = io.clock.now_ns() + round(self.options.answer_timeout_s * 1e9)
        data = bytearray()
        while len(data) < count and not io.cancel.is_set():
            remaining = (deadline - io.clock.now_ns()) / 1e9
            if remaining <= 0:
                break
            chunk = io.read(min(remaining, 0.05))
            if chunk:
                data += chunk
            else:
                io.clock.wait(0.0)
        return bytes(data)

    def _examine(self, io: DeviceIO, parameter: int, address: int | None = None) -> bytes | None:
        self._send(io, fp.examine(parameter, address))
        reply = self._read_exact(io, fp.EXAMINE_LENGTHS[parameter])
        return reply if len(reply) == fp.EXAMINE_LENGTHS[parameter] else None

    def _fail(self, io: DeviceIO, what: str) -> DeviceError:
        return DeviceError(f"{self.display_name} on {io.link.description}: {what}")

    def configure(self, io: DeviceIO, status: DeviceStatus) -> None:
        options = self.options
        self._send(io, fp.Command(fp.POINT))  # stops a stream; its answer is drained with any leftovers
        heard = io.drain(0.1)
        io.link.discard_input()
        self.decoder.reset()
        model = self._examine(io, fp.P_MODEL_ID)
        if model is None or not all(0x20 <= b < 0x7F for b in model):
            # Bytes without a valid answer are what a unit at another baud rate sends.
            garbage = bool(heard) or model is not None
            raise DeviceError(self.silence_message(io.link, options.answer_timeout_s, garbage))
        revision = self._examine(io, fp.P_REVISION)
        self._examine(io, fp.P_ERROR_CODE)  # reading clears it: an old error must not look like ours
        status.model = model.decode("ascii").strip() + (f" rev {revision[0]}.{revision[1]:02d}" if revision else "")
        if self.group_mode:
            self._join_flock(io, status)
        else:
            self._note_other_birds(io, status)
        for address in self._addresses:
            self._send(io, fp.Command(self.format, address=address))
            self._send(io, fp.hemisphere(options.hemisphere, address))
            scaling = 1 if options.range_in == 72 else 0
            self._send(io, fp.change(fp.P_POSITION_SCALING, fp.encode_word(scaling), address))
        self._send(io, fp.Command(fp.BUTTON_MODE, bytes([int(options.buttons)])))
        for text in options.init:
            io.write(bytes.fromhex(text))
        error = self._examine(io, fp.P_ERROR_CODE)
        if error is None:
            raise self._fail(io, "stopped answering during set-up")
        if error[0] != fp.ERROR_NONE:
            raise self._fail(io, f"refused a set-up command ({fp.error_words(error[0])})")
        crystal, count = self._examine(io, fp.P_CRYSTAL), self._examine(io, fp.P_RATE_COUNT)
        if crystal and count and fp.decode_word(crystal) and fp.decode_word(count):
            status.extra["rate_hz"] = round(fp.measurement_rate_hz(fp.decode_word(crystal), fp.decode_word(count)), 2)
        self.decoder.reset()
        self._duplicates.clear()
        self._awaiting.clear()
        if options.mode == "continuous":
            self._send(io, fp.Command(fp.STREAM))
        self._pacer.restart(self.clock.now_ns())

    def _note_other_birds(self, io: DeviceIO, status: DeviceStatus) -> None:
        """A standalone set-up on a unit with more birds on its bus reads only the first: say so,
        rather than stream one bird of a flock as if that were all there is."""
        system = self._examine(io, fp.P_SYSTEM_STATUS)
        on_bus = sum(1 for unit in system or b"" if unit & fp.UNIT_ACCESSIBLE)
        status.extra["birds_on_bus"] = on_bus
        if on_bus > 1:
            status.last_error = (
                f"{on_bus} birds are on the Fast Bird Bus but birds = 1: only bird 1 is read; set birds = "
                f"{on_bus} (in the config, or ?birds={on_bus} on a --device URL)"
            )
            log.warning("%s: %s", self.name, status.last_error)

    def _join_flock(self, io: DeviceIO, status: DeviceStatus) -> None:
        """Auto-configure the flock, group mode on, and check every bird is on the bus and running."""
        birds = self.options.birds
        io.wait(self.options.autoconfig_wait_s)
        self._send(io, fp.change(fp.P_AUTOCONFIG, bytes([birds])))
        io.wait(self.options.autoconfig_wait_s)
        self._send(io, fp.change(fp.P_GROUP_MODE, b"\x01"))
        system = self._examine(io, fp.P_SYSTEM_STATUS)
        if system is None:
            raise self._fail(io, "no answer to the FBB system status after auto-configuration")
        absent = [a for a in range(1, birds + 1) if not system[a - 1] & fp.UNIT_ACCESSIBLE]
        if absent:
            raise self._fail(io, f"birds {absent} are not on the Fast Bird Bus")
        stopped = [a for a in range(1, birds + 1) if not system[a - 1] & fp.UNIT_RUNNING]
        if stopped:
            raise self._fail(io, f"birds {stopped} are not running after auto-configuration")
        status.extra["sensors_missing"] = [a for a in range(1, birds + 1) if not system[a - 1] & fp.UNIT_SENSOR]

    @property
    def polled(self) -> bool:
        return self.options.mode == "polled"

    def poll(self, io: DeviceIO, now_ns: int) -> None:
        if self.options.mode != "polled":
            return
        if self._awaiting and now_ns < self._pacer.next_ns + self._pacer.period_ns:
            return  # the Flock complains if asked again before every bird has answered
        if self._pacer.due(now_ns):
            self._send(io, fp.Command(fp.POINT))
            self._awaiting = set(self.channels)

    def decode(self, data: bytes, t_host_ns: int, status: DeviceStatus) -> Sequence[Reading]:
        samples: list[Sample] = []
        for record in feed_counted(self.decoder, data, status):
            bird = record.address if record.address is not None else 1
            self._awaiting.discard(bird)
            self._duplicates.check(bird, record.words, status)
            if record.button is not None:
                status.extra["button"] = fp.BUTTONS[record.button]
            samples.append(self._sample(bird, record, t_host_ns))
        return samples

    def _sample(self, bird: int, record: fp.BirdRecord, t_host_ns: int) -> Sample:
        stated = record.quaternion is not None or record.matrix is not None or record.angles_deg is not None
        orientation = rotation_z_up(record.quaternion, record.angles_deg, record.matrix)
        return Sample(
            device=self.name,
            channel=bird,
            t_host_ns=t_host_ns,
            position=position_z_up(record.position_in(float(self.options.range_in)), METRES_PER_INCH),
            orientation=orientation if stated else (0.0, 0.0, 0.0, 1.0),
            valid=orientation is not None or not stated,  # an all-zero quaternion has no orientation
        )


FLOCK_MODEL = fp.encode_command(fp.examine(fp.P_MODEL_ID))
FLOCK_REVISION = fp.encode_command(fp.examine(fp.P_REVISION))


def probe(link: Link, baud: int, seconds: float, retry: bool) -> ProbeResult | None:
    """EXAMINE VALUE of the model ID and revision, which change nothing. Asked first of all the
    families: the Polhemus letters are commands to a Flock (``S`` would change its report rate),
    while these bytes only earn an error reply from a Polhemus unit. Asked twice on a retry: other
    rates' line noise may have left the Flock holding half a command (an FBB address prefix, say),
    which the first question then completes."""
    for _ in range(2 if retry else 1):
        answer = ask(link, FLOCK_MODEL, seconds)
        if len(answer) == fp.EXAMINE_LENGTHS[fp.P_MODEL_ID] and all(0x20 <= b < 0x7F for b in answer):
            break
    else:
        return None
    revision = ask(link, FLOCK_REVISION, seconds)
    model = answer.decode("ascii").strip()
    if len(revision) == 2:
        model += f", revision {revision[0]}.{revision[1]:02d}"
    return ProbeResult("flock", baud, model)


# The factory measurement rate (parameters 2 and 6: 20 MHz crystal, count 5862; about 103 Hz, the
# "about 100 Hz at most" of stream mode); in group mode every bird reports each cycle.
FACTORY_RATE_HZ = fp.measurement_rate_hz(20, 5862)


def line_load(options: FlockOptions) -> LineLoad:
    """A record per bird a cycle, all through the master's port (with the bird's address in group mode)."""
    record = fp.record_length(FORMATS[options.record_format], options.buttons, options.birds > 1)
    shortest = min(FORMATS, key=lambda name: fp.record_length(FORMATS[name], options.buttons, options.birds > 1))
    shorter = "" if shortest == options.record_format else f'record_format = "{shortest}"'
    return LineLoad(options.birds, record, "birds", shorter)


FAMILY = Family(
    name="flock",
    options=FlockOptions,
    serial_defaults=fp.SERIAL_DEFAULTS,
    build=FlockDriver,
    description="Ascension Flock of Birds, standalone or on the Fast Bird Bus, RS-232 (DIP switches ddd)",
    simulator="capd.simulators.flock",
    probe=probe,
    probe_rank=10,
    test_setups=(({}, {}), ({"sensors": "3"}, {"birds": 3})),
    nominal_rate_hz=lambda options: FACTORY_RATE_HZ,
    line_load=line_load,
)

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

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

from capd import quat
from capd.clock import Clock
from capd.drivers.flock import protocol as fp
from capd.drivers.lifecycle import DeviceIO, DeviceStatus, Driver, Family
from capd.drivers.links import SerialSettings
from capd.errors import DeviceError, Problem
from capd.frame import Reading, Sample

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
        if self.poll_hz <= 0 or self.watchdog_s <= 0 or self.answer_timeout_s <= 0:
            problems.append(Problem("poll_hz", "poll_hz, watchdog_s and answer_timeout_s must be positive"))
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
        self._last_words: dict[int, tuple[int, ...]] = {}
        self._next_poll_ns = 0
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
            meaning = fp.ERROR_MEANINGS.get(error[0], "see the Flock manual")
            raise self._fail(io, f"refused a set-up command (error code {error[0]}: {meaning})")
        crystal, count = self._examine(io, fp.P_CRYSTAL), self._examine(io, fp.P_RATE_COUNT)
        if crystal and count and fp.decode_word(crystal) and fp.decode_word(count):
            status.extra["rate_hz"] = round(fp.measurement_rate_hz(fp.decode_word(crystal), fp.decode_word(count)), 2)
        self.decoder.reset()
        self._last_words.clear()
        self._awaiting.clear()
        if options.mode == "continuous":
            self._send(io, fp.Command(fp.STREAM))
        self._next_poll_ns = self.clock.now_ns()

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

    def poll(self, io: DeviceIO, now_ns: int) -> None:
        if self.options.mode != "polled" or now_ns < self._next_poll_ns:
            return
        if self._awaiting and now_ns < self._next_poll_ns + round(1e9 / self.options.poll_hz):
            return  # the Flock complains if asked again before every bird has answered
        self._send(io, fp.Command(fp.POINT))
        self._awaiting = set(self.channels)
        self._next_poll_ns = max(self._next_poll_ns + round(1e9 / self.options.poll_hz), now_ns)

    def resync(self, io: DeviceIO) -> None:
        io.link.discard_input()
        self.decoder.reset()

    def decode(self, data: bytes, t_host_ns: int, status: DeviceStatus) -> Sequence[Reading]:
        garbage_before = self.decoder.garbage_bytes
        resyncs_before = self.decoder.resyncs
        records = self.decoder.feed(data)
        status.garbage_bytes += self.decoder.garbage_bytes - garbage_before
        status.resyncs += self.decoder.resyncs - resyncs_before
        samples: list[Sample] = []
        for record in records:
            status.records += 1
            bird = record.address if record.address is not None else 1
            self._awaiting.discard(bird)
            if self._last_words.get(bird) == record.words:
                status.duplicates += 1
            self._last_words[bird] = record.words
            if record.button is not None:
                status.extra["button"] = fp.BUTTONS[record.button]
            samples.append(self._sample(bird, record, t_host_ns))
        return samples

    def _sample(self, bird: int, record: fp.BirdRecord, t_host_ns: int) -> Sample:
        x, y, z = record.position_in(float(self.options.range_in)) or (0.0, 0.0, 0.0)
        wire: quat.Quaternion = (0.0, 0.0, 0.0, 1.0)
        valid = True
        if record.quaternion is not None:
            w, qx, qy, qz = record.quaternion
        elif record.matrix is not None:
            qx, qy, qz, w = quat.from_matrix(record.matrix)
        elif record.angles_deg is not None:
            qx, qy, qz, w = quat.from_zyx_degrees(*record.angles_deg)
        else:
            w, qx, qy, qz = 1.0, 0.0, 0.0, 0.0
        try:
            wire = quat.normalized((qx, qy, qz, w))
        except ValueError:
            valid = False  # an all-zero quaternion: no orientation in this record
        return Sample(
            device=self.name,
            channel=bird,
            t_host_ns=t_host_ns,
            position=(x * METRES_PER_INCH, -y * METRES_PER_INCH, -z * METRES_PER_INCH),
            orientation=quat.flip_y_z(wire),
            valid=valid,
        )


def _build(name: str, options: FlockOptions, clock: Clock) -> FlockDriver:
    return FlockDriver(name, options, clock)


FAMILY = Family(
    name="flock",
    options=FlockOptions,
    serial_defaults=SerialSettings(baud=115200),
    build=_build,
    description="Ascension Flock of Birds, standalone or on the Fast Bird Bus, RS-232 (DIP switches ddd)",
)

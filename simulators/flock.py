"""A simulated Ascension Flock of Birds, on the driver's own protocol module; not the driver.

The model is pure (bytes in, bytes out, time passed in); ``start`` serves it on a pseudo-terminal
for ``sim://flock`` links and ``capd sim flock``. One bird is a standalone unit (FBB address 0);
several are a flock on the Fast Bird Bus with the RS-232 port on the master, address 1. Like the
unit it powers up in point mode, POSITION/ANGLES, forward hemisphere, 36-inch range, and says
nothing until asked; a flock must be auto-configured before group mode or its other birds work.
It streams at the rate parameters 2 and 6 give (``measurement_rate_hz``: about 103 Hz), every
bird each cycle in group mode, and drops a cycle its line cannot carry within the cycle.

It keeps the unit's timing: after a power cycle it hears nothing for ``RESET_WAIT_S``, after an
FBB reset for ``FBB_RESET_WAIT_S``, after auto-configuration for ``AUTOCONFIG_WAIT_S``. What it
does not accept (an unknown command, a parameter it cannot change, group mode on a standalone
unit) it answers with silence and an error code that EXAMINE VALUE 10 reads, as the unit does.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from capd import quat
from capd.clock import Clock
from capd.drivers.flock import protocol as fp
from capd.simulators import SimulatedDevice
from capd.simulators.line import Cycles, LineUnit

INCHES_PER_METRE = 1.0 / 0.0254
CRYSTAL_MHZ = 20  # [inferred] with RATE_COUNT, gives the unit's familiar 103.3 Hz
RATE_COUNT = 5862
MODEL_ID = "6DFOB     "
REVISION = (3, 67)
_DEAF_AFTER = {fp.FBB_RESET: fp.FBB_RESET_WAIT_S}


@dataclass
class FlockModel(LineUnit[fp.Command]):
    """The unit's state machine; the simulator's half of ``drivers.flock.protocol``."""

    birds: int = 1
    baud: int = fp.SERIAL_DEFAULTS.baud
    crystal_mhz: int = CRYSTAL_MHZ
    rate_count: int = RATE_COUNT
    streaming: bool = False
    group_mode: bool = False
    button_mode: bool = False
    asleep: bool = False
    autoconfigured: bool = False
    position_scaling: int = 0
    report_every: int = 1
    error_code: int = fp.ERROR_NONE
    formats: dict[int, int] = field(default_factory=dict)  # by bird
    hemispheres: dict[int, tuple[int, int]] = field(default_factory=dict)  # by bird
    _cycles: Cycles = field(default_factory=lambda: Cycles(advance=math.floor))

    def __post_init__(self) -> None:
        if not 1 <= self.birds <= 14:
            raise ValueError("a simulated Flock of Birds has 1-14 birds (normal addressing)")
        self._power_on(fp.CommandDecoder(), self.baud, self.birds)
        self.autoconfigured = self.standalone

    @property
    def standalone(self) -> bool:
        return self.birds == 1

    @property
    def sensor_count(self) -> int:
        return self.birds

    @property
    def rate_hz(self) -> float:
        return fp.measurement_rate_hz(self.crystal_mhz, self.rate_count)

    def address_of(self, bird: int) -> int:
        return fp.STANDALONE_ADDRESS if self.standalone else bird

    def _bird_at(self, address: int | None) -> int | None:
        """The bird a command addressed (None: the master, on the RS-232 port)."""
        if address is None or (self.standalone and address == fp.STANDALONE_ADDRESS):
            return 1
        return address if 1 <= address <= self.birds else None

    # ------------------------------------------------------------------ what the unit reports

    @property
    def full_scale_in(self) -> float:
        return fp.POSITION_FULL_SCALE_IN[self.position_scaling]

    def record_for(self, bird: int, t_ns: int) -> fp.BirdRecord:
        toward = fp.hemisphere_vector(*self.hemispheres.get(bird, fp.HEMISPHERES["forward"]))
        position, wire = self._device_pose(bird, t_ns, INCHES_PER_METRE, toward)  # X forward, Y right, Z down
        qx, qy, qz, qw = wire
        fmt = self.formats.get(bird, fp.FORMAT_POSITION_ANGLES)
        layout = fp.LAYOUTS[fmt]
        words = [0] * layout.words
        scale = self.full_scale_in
        if layout.position is not None:
            words[layout.position : layout.position + 3] = (fp.word_from(v, scale) for v in position)
        if layout.angles is not None:
            angles = quat.to_zyx_degrees(wire)
            words[layout.angles : layout.angles + 3] = (fp.word_from(v, fp.ANGLE_FULL_SCALE_DEG) for v in angles)
        if layout.quaternion is not None:
            words[layout.quaternion : layout.quaternion + 4] = (fp.word_from(v, 1.0) for v in (qw, qx, qy, qz))
        if layout.matrix is not None:
            matrix = quat.to_matrix(wire)
            words[layout.matrix : layout.matrix + 9] = (fp.word_from(v, 1.0) for v in matrix)
        return fp.BirdRecord(
            fmt,
            tuple(words),
            0x00 if self.button_mode else None,
            bird if self.group_mode else None,
        )

    def _records(self, t_ns: int, birds: list[int]) -> bytes:
        return b"".join(fp.encode_record(self.record_for(b, t_ns)) for b in birds if b in self.connected)

    def _reporting_birds(self, target: int) -> list[int]:
        return list(range(1, self.birds + 1)) if self.group_mode else [target]

    # ---------------------------------------------------------------------------- commands

    def _refuse(self, code: int = fp.ERROR_INVALID_COMMAND) -> None:
        self.error_code = code

    def _act(self, command: fp.Command, now_ns: int) -> None:
        code, data = command.code, command.data
        bird = self._bird_at(command.address)
        if bird is None:
            self._refuse(fp.ERROR_NO_FBB_RESPONSE)
            return
        if code == fp.POINT:
            self.streaming = False
            self._cycles.stop()
            birds = [b for b in self._reporting_birds(bird) if b in self.connected]
            self._send_records(self._records(now_ns, birds), birds, now_ns)
        elif code == fp.STREAM:
            if not self.asleep:
                self.streaming = True
                self._cycles.start(now_ns)
        elif code in fp.LAYOUTS:
            self.formats[bird] = code
        elif code == fp.BUTTON_MODE:
            self.button_mode = bool(data[0])
        elif code == fp.BUTTON_READ:
            self._line.send(b"\x00", now_ns)
        elif code == fp.HEMISPHERE:
            self._set_hemisphere(bird, data)
        elif code == fp.RUN:
            self.asleep = False
        elif code == fp.SLEEP:
            self.asleep, self.streaming = True, False
        elif code == fp.FBB_RESET:
            self._reset()
            self._deaf_for(now_ns, _DEAF_AFTER[code])
        elif code == fp.EXAMINE:
            reply = self._examine(data[0], bird)
            if reply is None:
                self._refuse()
            else:
                self._line.send(reply, now_ns)
        elif code == fp.CHANGE:
            self._change(data[0], data[1:], bird, now_ns)
        elif code in fp.REPORT_EVERY:
            self.report_every = fp.REPORT_EVERY[code]
        elif code not in (fp.NEXT_TRANSMITTER, fp.CRT_SYNC, fp.XON, fp.XOFF):
            self._refuse()

    def _set_hemisphere(self, bird: int, data: bytes) -> bool:
        hemisphere = (data[0], data[1])
        if hemisphere not in fp.HEMISPHERE_NAMES:
            self._refuse()
            return False
        self.hemispheres[bird] = hemisphere
        return True

    def _bird_status(self, bird: int) -> int:
        fmt = self.formats.get(bird, fp.FORMAT_POSITION_ANGLES)
        word = fp.STATUS_INITIALISED | (fp.LAYOUTS[fmt].status_code << 1)
        word |= fp.STATUS_MASTER if bird == 1 else 0
        word |= fp.STATUS_SLEEPING if self.asleep else fp.STATUS_RUNNING
        word |= fp.STATUS_STREAMING if self.streaming else 0
        word |= fp.STATUS_ERROR if self.error_code else 0
        return word

    def _unit_byte(self, address: int) -> int:
        if not 1 <= address <= self.birds:
            return 0
        running = self.autoconfigured and not self.asleep
        value = fp.UNIT_ACCESSIBLE | (fp.UNIT_RUNNING if running else 0)
        return value | (fp.UNIT_SENSOR if address in self.connected else 0)

    def _examine(self, parameter: int, bird: int) -> bytes | None:
        if parameter not in fp.EXAMINE_LENGTHS:
            return None
        replies: dict[int, bytes] = {
            fp.P_BIRD_STATUS: fp.encode_word(self._bird_status(bird)),
            fp.P_REVISION: bytes(REVISION),
            fp.P_CRYSTAL: fp.encode_word(self.crystal_mhz),
            fp.P_POSITION_SCALING: fp.encode_word(self.position_scaling),
            fp.P_RATE_COUNT: fp.encode_word(self.rate_count),
            fp.P_RATE: fp.encode_word(round(self.rate_hz)),
            fp.P_ERROR_CODE: bytes([self.error_code]),
            fp.P_MODEL_ID: MODEL_ID.encode("ascii"),
            fp.P_ADDRESS_MODE: b"\x00",
            fp.P_FBB_ADDRESS: bytes([self.address_of(bird)]),
            fp.P_HEMISPHERE: bytes(self.hemispheres.get(bird, fp.HEMISPHERES["forward"])),
            fp.P_GROUP_MODE: bytes([int(self.group_mode)]),
            fp.P_SYSTEM_STATUS: bytes(self._unit_byte(a) for a in range(1, 15)),
            fp.P_AUTOCONFIG: bytes([0 if self.standalone else self.birds]) + bytes(4),
        }
        if parameter == fp.P_ERROR_CODE:
            self.error_code = fp.ERROR_NONE  # reading the error code clears it
        return replies.get(parameter, bytes(fp.EXAMINE_LENGTHS[parameter]))

    def _change(self, parameter: int, value: bytes, bird: int, now_ns: int) -> None:
        if parameter == fp.P_POSITION_SCALING and fp.decode_word(value) in fp.POSITION_FULL_SCALE_IN:
            self.position_scaling = fp.decode_word(value)
        elif parameter == fp.P_RATE_COUNT and fp.decode_word(value) > 0:
            self.rate_count = fp.decode_word(value)
        elif parameter == fp.P_HEMISPHERE:
            self._set_hemisphere(bird, value)
        elif parameter == fp.P_GROUP_MODE and not self.standalone and self.autoconfigured:
            self.group_mode = bool(value[0])
        elif parameter == fp.P_AUTOCONFIG and not self.standalone:
            if 1 <= value[0] <= self.birds:
                self.autoconfigured = True
                self._deaf_for(now_ns, fp.AUTOCONFIG_WAIT_S)
            else:
                self.autoconfigured = False
                self._refuse(fp.ERROR_NO_FBB_RESPONSE)
        elif parameter in (fp.P_FILTER, 5, 12, 13):
            pass  # accepted; the simulated field has no noise to filter
        else:
            self._refuse()

    def _reset(self) -> None:
        self.streaming = self.group_mode = self.button_mode = self.asleep = False
        self.autoconfigured = self.standalone
        self.position_scaling = 0
        self.report_every = 1
        self.formats.clear()
        self.hemispheres.clear()
        self._cycles.stop()
        self._line.clear()
        self._commands = fp.CommandDecoder()

    # ------------------------------------------------------------------------------ faults

    def power_cycle(self, now_ns: int) -> None:
        """Lose power (or a pulse on the reset line) and boot: defaults, deaf for ``RESET_WAIT_S``."""
        self._reset()
        self.error_code = fp.ERROR_NONE
        self._deaf_for(now_ns, fp.RESET_WAIT_S)

    # ------------------------------------------------------------------------------ output

    def poll(self, now_ns: int) -> bytes:
        """Everything the unit has finished putting on the line by ``now_ns``."""
        cycle_ns = 1e9 / self.rate_hz
        if self.streaming:
            for sampled in self._cycles.due(now_ns, cycle_ns):
                if self._cycles.index % self.report_every == 0:
                    birds = [b for b in self._reporting_birds(1) if b in self.connected]
                    records = self._records(sampled, birds)
                    if records:
                        self._send_records(records, birds, sampled, drop_late_ns=cycle_ns * self.report_every)
        return self._line.poll(now_ns)

    def _cycle_due_ns(self) -> int | None:
        return self._cycles.next_ns if self.streaming else None


def model_from_params(params: Mapping[str, str]) -> FlockModel:
    """A model from ``sim://flock?sensors=3&baud=115200&rate_count=5862`` parameters."""
    return FlockModel(
        birds=int(params.get("sensors", params.get("stations", "1"))),
        baud=int(params.get("baud", str(fp.SERIAL_DEFAULTS.baud))),
        rate_count=int(params.get("rate_count", str(RATE_COUNT))),
    )


def start(params: Mapping[str, str], clock: Clock) -> SimulatedDevice:
    """Serve a simulated Flock of Birds on a new pseudo-terminal (for ``sim://flock`` links)."""
    from capd.simulators.pty import serve_started  # noqa: PLC0415 - keeps the model importable alone

    return serve_started(model_from_params(params), params, clock, fp.SERIAL_DEFAULTS)

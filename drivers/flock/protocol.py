"""The Ascension Flock of Birds wire protocol, both directions; pure: no port, no clock, no thread.

Facts follow ``shared/reference/protocols.md`` §4. Commands are binary with no terminator: one
command byte, optionally preceded by an RS232-TO-FBB address prefix (``0xF0+a`` for addresses
0-15, ``0xE0+a-16`` for 16-30) and followed by a fixed number of data bytes (``CHANGE VALUE``'s
length depends on its parameter). Data records are 16-bit words sent LS byte first as 14 bits
(LS byte bits 6-0 = word bits 8-2, MS byte bits 6-0 = word bits 15-9), bit 7 of the very first
byte being the phasing bit and of no other; then a button byte in button mode and the bird's
FBB address in group mode. EXAMINE VALUE replies are raw bytes of a length fixed by the
parameter, with no phasing bit, so they are read by count, not through the record decoder.
Values stay in the unit's units (inches, degrees) and axes (X forward, Y right, Z down).
"""

from __future__ import annotations

import struct
from array import array
from dataclasses import dataclass, field
from typing import NamedTuple

from capd.drivers.wire import DecoderBase, SerialSettings
from capd.errors import ProtocolError

SERIAL_DEFAULTS = SerialSettings(baud=115200)  # the rate capd expects the Flock's DIP switches at

PHASING_BIT = 0x80
MAX_ADDRESS = 30  # expanded addressing; normal addressing stops at 14
STANDALONE_ADDRESS = 0

# Commands (one byte each).
STREAM, POINT, RUN, SLEEP = 0x40, 0x42, 0x46, 0x47
BUTTON_MODE, BUTTON_READ, HEMISPHERE = 0x4D, 0x4E, 0x4C
FBB_RESET, NEXT_TRANSMITTER, EXAMINE, CHANGE = 0x2F, 0x30, 0x4F, 0x50
CRT_SYNC = 0x41
REPORT_EVERY = {0x51: 1, 0x52: 2, 0x53: 8, 0x54: 32}  # Q R S T: every 1st, 2nd, 8th, 32nd cycle
XON, XOFF = 0x11, 0x13

# Record formats: command byte -> (name, word count, offsets of position/angles/matrix/quaternion).
FORMAT_POSITION, FORMAT_ANGLES, FORMAT_MATRIX = 0x56, 0x57, 0x58
FORMAT_POSITION_ANGLES, FORMAT_POSITION_MATRIX = 0x59, 0x5A
FORMAT_QUATERNION, FORMAT_POSITION_QUATERNION = 0x5C, 0x5D


@dataclass(frozen=True, slots=True)
class Layout:
    """Where each value sits among a record format's words (None: the format lacks it)."""

    name: str
    words: int
    status_code: int  # the format's number in bits 1-4 of the bird-status word
    position: int | None = None
    angles: int | None = None
    matrix: int | None = None
    quaternion: int | None = None


LAYOUTS: dict[int, Layout] = {
    FORMAT_POSITION: Layout("POSITION", 3, 1, position=0),
    FORMAT_ANGLES: Layout("ANGLES", 3, 2, angles=0),
    FORMAT_MATRIX: Layout("MATRIX", 9, 3, matrix=0),
    FORMAT_POSITION_ANGLES: Layout("POSITION/ANGLES", 6, 4, position=0, angles=3),
    FORMAT_POSITION_MATRIX: Layout("POSITION/MATRIX", 12, 5, position=0, matrix=3),
    FORMAT_QUATERNION: Layout("QUATERNION", 4, 7, quaternion=0),
    FORMAT_POSITION_QUATERNION: Layout("POSITION/QUATERNION", 7, 8, position=0, quaternion=3),
}
FORMAT_BY_NAME = {layout.name: code for code, layout in LAYOUTS.items()}

# Buttons (a bird mouse): not independent bits.
BUTTONS = {0x00: "none", 0x10: "left", 0x30: "middle", 0x70: "right"}

# Hemisphere command data: (axis, sign).
HEMISPHERES: dict[str, tuple[int, int]] = {
    "forward": (0x00, 0x00),
    "aft": (0x00, 0x01),
    "right": (0x06, 0x00),
    "left": (0x06, 0x01),
    "lower": (0x0C, 0x00),
    "upper": (0x0C, 0x01),
}
HEMISPHERE_NAMES = {value: key for key, value in HEMISPHERES.items()}

# EXAMINE/CHANGE parameters and their reply (examine) and data (change) lengths.
P_BIRD_STATUS, P_REVISION, P_CRYSTAL, P_POSITION_SCALING = 0, 1, 2, 3
P_FILTER, P_RATE_COUNT, P_RATE, P_ERROR_CODE, P_MODEL_ID = 4, 6, 7, 10, 15
P_EXPANDED_ERROR, P_ADDRESS_MODE, P_FBB_ADDRESS, P_HEMISPHERE = 16, 19, 21, 22
P_GROUP_MODE, P_SYSTEM_STATUS, P_AUTOCONFIG = 35, 36, 50
EXAMINE_LENGTHS: dict[int, int] = {
    P_BIRD_STATUS: 2,
    P_REVISION: 2,
    P_CRYSTAL: 2,
    P_POSITION_SCALING: 2,
    P_FILTER: 2,
    5: 14,
    P_RATE_COUNT: 2,
    P_RATE: 2,
    P_ERROR_CODE: 1,
    12: 14,
    13: 14,
    P_MODEL_ID: 10,
    P_EXPANDED_ERROR: 2,
    P_ADDRESS_MODE: 1,
    P_FBB_ADDRESS: 1,
    P_HEMISPHERE: 2,
    25: 2,
    26: 2,
    27: 2,
    P_GROUP_MODE: 1,
    P_SYSTEM_STATUS: 14,
    P_AUTOCONFIG: 5,
}
CHANGE_LENGTHS: dict[int, int] = {
    P_POSITION_SCALING: 2,
    P_FILTER: 2,
    5: 14,
    P_RATE_COUNT: 2,
    12: 14,
    13: 14,
    P_HEMISPHERE: 2,
    P_GROUP_MODE: 1,
    P_AUTOCONFIG: 1,
}
_DATA_LENGTHS = {BUTTON_MODE: 1, HEMISPHERE: 2, NEXT_TRANSMITTER: 1, EXAMINE: 1, CRT_SYNC: 1}

# Bird-status word (parameter 0) and per-unit FBB status byte (parameter 36).
STATUS_MASTER, STATUS_INITIALISED, STATUS_ERROR, STATUS_RUNNING = 0x8000, 0x4000, 0x2000, 0x1000
STATUS_SLEEPING, STATUS_STREAMING = 0x0020, 0x0001
UNIT_ACCESSIBLE, UNIT_RUNNING, UNIT_SENSOR, UNIT_ERT = 0x80, 0x40, 0x20, 0x10

# Error codes (parameter 10), the ones capd names; VRPN's printError has all 36.
ERROR_NONE, ERROR_INVALID_COMMAND, ERROR_NO_FBB_RESPONSE = 0, 6, 13
ERROR_MEANINGS = {
    ERROR_NONE: "no error",
    ERROR_INVALID_COMMAND: "invalid RS-232 command",
    11: "RS-232 overrun or framing error",
    ERROR_NO_FBB_RESPONSE: "no response on the Fast Bird Bus",
    29: "transmitter not accessible",
    30: "extended range transmitter not attached",
    32: "sensor saturated",
    34: "watchdog",
}
# What to do about them.
ERROR_ADVICE = {
    ERROR_INVALID_COMMAND: "remove the command from init, or check it against the manual",
    11: "check the baud rate and the cable",
    ERROR_NO_FBB_RESPONSE: "check that every bird is powered and on the bus, and that birds matches the flock",
    29: "check the transmitter's cable and the bird it hangs on",
    30: "connect the extended range transmitter, or set range_in to 36",
    32: "move the sensor away from the transmitter or metal",
}


def error_words(code: int) -> str:
    """An error code as a sentence saying what it is and what to do."""
    meaning = ERROR_MEANINGS.get(code, f"error {code}")
    return f"{meaning}: {ERROR_ADVICE.get(code, 'see the error table in the Flock manual')}"


# Scales: inches of full scale by parameter 3 (an extended range transmitter, which capd does not
# drive, has 144 in).
POSITION_FULL_SCALE_IN = {0: 36.0, 1: 72.0}
ANGLE_FULL_SCALE_DEG = 180.0
WORD_SCALE = 32768.0

# The unit's own timing: after a reset line pulse, after an FBB reset, around autoconfig.
RESET_WAIT_S = 2.0
FBB_RESET_WAIT_S = 0.6
AUTOCONFIG_WAIT_S = 0.3


def measurement_rate_hz(crystal_mhz: int, rate_count: int) -> float:
    """The stream rate from parameters 2 and 6 (VRPN's formula)."""
    return 1000.0 / (4.0 * rate_count * (8.0 / crystal_mhz) / 1000.0 + 0.3)


def record_length(fmt: int, button_mode: bool, group_mode: bool) -> int:
    return 2 * LAYOUTS[fmt].words + int(button_mode) + int(group_mode)


# ---------------------------------------------------------------------------------- commands


@dataclass(frozen=True, slots=True)
class Command:
    """One command: its byte, its data, and the FBB address it is sent to (None: the unit on
    the RS-232 port)."""

    code: int
    data: bytes = b""
    address: int | None = None


def address_prefix(address: int) -> bytes:
    """The RS232-TO-FBB prefix for ``address`` (0-30)."""
    if 0 <= address <= 15:
        return bytes([0xF0 + address])
    if 16 <= address <= MAX_ADDRESS:
        return bytes([0xE0 + address - 16])
    raise ValueError(f"FBB address {address} is outside 0-{MAX_ADDRESS}")


def encode_command(command: Command) -> bytes:
    prefix = b"" if command.address is None else address_prefix(command.address)
    return prefix + bytes([command.code]) + command.data


def examine(parameter: int, address: int | None = None) -> Command:
    return Command(EXAMINE, bytes([parameter]), address)


def change(parameter: int, data: bytes, address: int | None = None) -> Command:
    if CHANGE_LENGTHS.get(parameter) != len(data):
        raise ValueError(f"parameter {parameter} takes {CHANGE_LENGTHS.get(parameter)} data bytes")
    return Command(CHANGE, bytes([parameter]) + data, address)


def hemisphere(name: str, address: int | None = None) -> Command:
    return Command(HEMISPHERE, bytes(HEMISPHERES[name]), address)


def data_length(code: int, first_data: int | None) -> int | None:
    """How many data bytes follow command ``code``; None while that depends on a byte not yet seen."""
    if code == CHANGE:
        if first_data is None:
            return None
        return 1 + CHANGE_LENGTHS.get(first_data, 0)
    return _DATA_LENGTHS.get(code, 0)


@dataclass
class CommandDecoder:
    """The unit's side: host bytes into commands, address prefixes and data lengths included."""

    _pending: bytearray = field(default_factory=bytearray)

    def feed(self, data: bytes) -> list[Command]:
        commands: list[Command] = []
        self._pending += data
        while self._pending:
            parsed = self._parse()
            if parsed is None:
                break
            command, used = parsed
            del self._pending[:used]
            commands.append(command)
        return commands

    def _parse(self) -> tuple[Command, int] | None:
        pending = self._pending
        address: int | None = None
        pos = 0
        first = pending[0]
        if first >= 0xF0:
            address, pos = first - 0xF0, 1
        elif 0xE0 <= first < 0xF0:
            address, pos = first - 0xE0 + 16, 1
        if len(pending) <= pos:
            return None
        code = pending[pos]
        pos += 1
        length = data_length(code, pending[pos] if len(pending) > pos else None)
        if length is None or len(pending) < pos + length:
            return None
        return Command(code, bytes(pending[pos : pos + length]), address), pos + length

    def reset(self) -> None:
        self._pending.clear()


# ------------------------------------------------------------------------- examine replies


def encode_word(value: int) -> bytes:
    """A parameter word as EXAMINE returns it: LS byte first, plain 8 bits."""
    return struct.pack("<H", value & 0xFFFF)


def decode_word(data: bytes) -> int:
    value: int = struct.unpack("<H", data[:2])[0]
    return value


# ------------------------------------------------------------------------------------ records


class BirdRecord(NamedTuple):
    """One bird's data record as rebuilt 16-bit words (their two low bits are always 0).

    A named tuple rather than a frozen dataclass, which costs several times more to build."""

    format: int
    words: tuple[int, ...]
    button: int | None = None  # present in button mode
    address: int | None = None  # present in group mode

    def _slice(self, offset: int | None, count: int) -> tuple[int, ...] | None:
        return None if offset is None else self.words[offset : offset + count]

    def position_in(self, full_scale_in: float) -> tuple[float, float, float] | None:
        words = self._slice(LAYOUTS[self.format].position, 3)
        if words is None:
            return None
        scale = full_scale_in / WORD_SCALE
        return (words[0] * scale, words[1] * scale, words[2] * scale)

    @property
    def angles_deg(self) -> tuple[float, float, float] | None:
        """Azimuth (about Z), elevation (about Y), roll (about X), degrees."""
        words = self._slice(LAYOUTS[self.format].angles, 3)
        if words is None:
            return None
        scale = ANGLE_FULL_SCALE_DEG / WORD_SCALE
        return (words[0] * scale, words[1] * scale, words[2] * scale)

    @property
    def quaternion(self) -> tuple[float, float, float, float] | None:
        """q0 (scalar), q1, q2, q3."""
        words = self._slice(LAYOUTS[self.format].quaternion, 4)
        if words is None:
            return None
        return (words[0] / WORD_SCALE, words[1] / WORD_SCALE, words[2] / WORD_SCALE, words[3] / WORD_SCALE)

    @property
    def matrix(self) -> tuple[float, ...] | None:
        """The nine matrix elements in the order sent."""
        words = self._slice(LAYOUTS[self.format].matrix, 9)
        return None if words is None else tuple(w / WORD_SCALE for w in words)


def word_from(value: float, full_scale: float) -> int:
    """The 16-bit word for ``value`` of ``full_scale`` (clamped; low two bits dropped as sent)."""
    raw = round(value / full_scale * WORD_SCALE)
    return max(-32768, min(32764, raw)) & ~0x3


def encode_record(record: BirdRecord) -> bytes:
    """The wire bytes of ``record`` (the simulator's half)."""
    out = bytearray()
    for word in record.words:
        unsigned = word & 0xFFFF
        out.append((unsigned >> 2) & 0x7F)
        out.append((unsigned >> 9) & 0x7F)
    out[0] |= PHASING_BIT
    if record.button is not None:
        out.append(record.button)
    if record.address is not None:
        out.append(record.address)
    return bytes(out)


def _rebuild_word(raw: int) -> int:
    """The word from its two wire bytes read as one little-endian 16-bit value."""
    word = (((raw >> 1) & 0x3F80) | (raw & 0x7F)) << 2
    return word - 0x10000 if word & 0x8000 else word


_WORD_OF_RAW = array("h", (_rebuild_word(raw) for raw in range(0x10000)))  # 128 kB: decode by lookup


class RecordDecoder(DecoderBase[BirdRecord]):
    """The host's side: wire bytes into records of the configured format and modes.

    A record starts at a byte with the phasing bit; a phasing bit anywhere else in the record
    means the record was torn, and decoding restarts at that byte (as IGSTK does).
    """

    def __init__(
        self, fmt: int = FORMAT_POSITION_ANGLES, *, button_mode: bool = False, group_mode: bool = False
    ) -> None:
        super().__init__()
        self.configure(fmt, button_mode=button_mode, group_mode=group_mode)

    def configure(self, fmt: int, *, button_mode: bool, group_mode: bool) -> None:
        if fmt not in LAYOUTS:
            raise ValueError(f"record format {fmt:#04x} is not one of the Flock's")
        self.format = fmt
        self.button_mode = button_mode
        self.group_mode = group_mode
        self.length = record_length(fmt, button_mode, group_mode)
        self._words = struct.Struct(f"<{LAYOUTS[fmt].words}H")

    def decode_one(self, buffer: bytes | bytearray, start: int) -> tuple[BirdRecord, int] | None:
        if not buffer[start] & PHASING_BIT:
            raise ProtocolError(f"byte {buffer[start]:#04x} has no phasing bit")
        end = start + self.length
        rest = buffer[start + 1 : end]
        if rest and max(rest) & PHASING_BIT:
            raise ProtocolError("phasing bit inside a record")
        if len(buffer) < end:
            return None
        words = tuple(map(_WORD_OF_RAW.__getitem__, self._words.unpack_from(buffer, start)))
        pos = start + self._words.size
        button: int | None = None
        address: int | None = None
        if self.button_mode:
            button = buffer[pos]
            if button not in BUTTONS:
                raise ProtocolError(f"button byte {button:#04x} is not a button code")
            pos += 1
        if self.group_mode:
            address = buffer[pos]
            if not 1 <= address <= MAX_ADDRESS:
                raise ProtocolError(f"address byte {address} is not a bird address")
        return BirdRecord(self.format, words, button, address), end


# ------------------------------------------------------------------ orientation conventions
# MATRIX records: the reference leaves the element order open (IGSTK reads columns); capd's
# simulator and driver both send and read the rows of the matrix that rotates sensor axes into
# transmitter axes (``capd.quat.to_matrix``), the rotation the ANGLES and QUATERNION records give.


def hemisphere_vector(axis: int, sign: int) -> tuple[float, float, float]:
    """The unit vector toward a hemisphere given as HEMISPHERE data (axis 0/6/12, sign 0/1)."""
    unit = -1.0 if sign else 1.0
    return {0x00: (unit, 0.0, 0.0), 0x06: (0.0, unit, 0.0), 0x0C: (0.0, 0.0, unit)}[axis]

"""The Polhemus FASTRAK wire protocol, both directions; pure: no port, no clock, no thread.

The driver encodes commands and decodes records; the simulator decodes commands and encodes
records, with the same tables. Facts follow ``shared/reference/protocols.md`` §1: ASCII and binary
(IEEE-754, little-endian) pose records laid out by each station's output list, ``'2'`` reply
records (status ``S``, station state ``l``, output list ``O``, command error ``E``), and the
command letters. Values stay in the unit's own units and axes here; the driver converts.

Station characters are ``'1'``–``'4'`` on a FASTRAK; like the IS-900, which counts stations in hex
up to ``'C'``, capd also reads ``'5'``–``'9'`` and ``'A'``–``'G'`` (up to 16 stations), which its
simulator uses to load-test a rig larger than a FASTRAK.
"""

from __future__ import annotations

import functools
import math
import operator
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from capd.drivers.wire import DecoderBase, SerialSettings
from capd.errors import ProtocolError

SERIAL_DEFAULTS = SerialSettings(baud=115200)  # the rate capd expects the unit set to

STATION_CHARS = "123456789ABCDEFG"
MAX_STATIONS = len(STATION_CHARS)
CR, LF = 0x0D, 0x0A
CRLF = b"\r\n"
MAX_REPLY_BYTES = 254

# Output-list items capd reads: item number -> (name, value count, ASCII field width).
# 0 and 1 are separators; 5x items are the extended-precision twins of the x items.
ITEM_SPACE, ITEM_CRLF = 0, 1
ITEM_POSITION, ITEM_EULER, ITEM_QUATERNION, ITEM_STYLUS = 2, 4, 11, 16
_VALUE_ITEMS: dict[int, tuple[str, int, int]] = {
    2: ("position", 3, 7),
    4: ("euler", 3, 7),
    5: ("x_cosines", 3, 7),
    6: ("y_cosines", 3, 7),
    7: ("z_cosines", 3, 7),
    11: ("quaternion", 4, 7),
    52: ("position", 3, 13),
    54: ("euler", 3, 13),
    55: ("x_cosines", 3, 13),
    56: ("y_cosines", 3, 13),
    57: ("z_cosines", 3, 13),
    61: ("quaternion", 4, 13),
}
_SEPARATORS = {0: b" ", 50: b" ", 1: CRLF, 51: CRLF}
_STYLUS_ITEMS = {16, 66}
DEFAULT_OUTPUT_LIST = (2, 4, 1)

# Commands that are one character with no terminator (FT-MAN p.34-35), plus the control codes.
SINGLE_CHAR_COMMANDS = frozenset("cCfFuUPSW") | frozenset("\x19\x0b\x13\x11")
REINITIALIZE = "\x19"

STATUS_LENGTH = 55
FLAG_BINARY, FLAG_METRIC, FLAG_COMPENSATION, FLAG_CONTINUOUS = 0x1, 0x2, 0x4, 0x8
FLAGS_ALWAYS_SET = 0x3F0  # bits 4-9 read as set on every unit: "3F0" is ASCII, inches, polled


def station_char(station: int) -> str:
    if not 1 <= station <= MAX_STATIONS:
        raise ValueError(f"station {station} is outside 1-{MAX_STATIONS}")
    return STATION_CHARS[station - 1]


def _station_number(byte: int) -> int:
    index = STATION_CHARS.find(chr(byte))
    if index < 0:
        raise ProtocolError(f"station byte {byte:#04x} is not a station")
    return index + 1


@dataclass(frozen=True, slots=True)
class RecordFormat:
    """How one station's pose records are laid out: ASCII or binary, and the output list."""

    binary: bool = False
    items: tuple[int, ...] = DEFAULT_OUTPUT_LIST

    def __post_init__(self) -> None:
        unknown = [i for i in self.items if i not in _VALUE_ITEMS and i not in _SEPARATORS and i not in _STYLUS_ITEMS]
        if unknown:
            raise ValueError(f"output-list items capd does not read: {unknown}")

    @property
    def length(self) -> int:
        return _record_length(self)


@functools.cache
def _record_length(fmt: RecordFormat) -> int:
    size = 3
    for item in fmt.items:
        if item in _SEPARATORS:
            size += len(_SEPARATORS[item])
        elif item in _STYLUS_ITEMS:
            size += 2
        else:
            _, count, width = _VALUE_ITEMS[item]
            size += count * (4 if fmt.binary else width)
    return size


class PoseRecord(NamedTuple):
    """One station's data record, in the unit's units (inches or cm, degrees) and axes.

    A named tuple, like ``capd.frame.Sample``: bursts of these are built on the frame path."""

    station: int
    error: str = " "  # the system error code; a space when there is none
    position: tuple[float, float, float] | None = None
    euler: tuple[float, float, float] | None = None  # azimuth, elevation, roll
    quaternion: tuple[float, float, float, float] | None = None  # w, x, y, z as on the wire
    x_cosines: tuple[float, float, float] | None = None
    y_cosines: tuple[float, float, float] | None = None
    z_cosines: tuple[float, float, float] | None = None
    stylus: bool | None = None


class ModeFlags:
    """The output modes a FASTRAK-style status reply's ``flags`` state (the Isotrak's too)."""

    __slots__ = ()
    flags: int

    @property
    def binary(self) -> bool:
        return bool(self.flags & FLAG_BINARY)

    @property
    def metric(self) -> bool:
        return bool(self.flags & FLAG_METRIC)

    @property
    def continuous(self) -> bool:
        return bool(self.flags & FLAG_CONTINUOUS)


@dataclass(frozen=True, slots=True)
class StatusRecord(ModeFlags):
    """The 55-byte reply to ``S``."""

    station: int
    flags: int
    bit_error: str = "   "
    sensor_map: int = 0xF
    version: str = "3.0   "
    system_id: str = "capd FASTRAK simulator"


@dataclass(frozen=True, slots=True)
class StationStateRecord:
    """The reply to ``l<st>``: byte 4 is the requested station, bytes 5-7 stations 2-4."""

    station: int
    states: tuple[bool, ...]


@dataclass(frozen=True, slots=True)
class OutputListRecord:
    """The reply to ``O<st>``: the station's output list."""

    station: int
    items: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class ErrorRecord:
    """The reply to a command the unit refused: ``code`` -99 is an unknown command."""

    command: str
    code: int


Record = PoseRecord | StatusRecord | StationStateRecord | OutputListRecord | ErrorRecord

# What an error record's code means (FT-MAN p.89).
ERROR_MEANINGS: dict[int, str] = {
    -1: "a field is missing",
    -2: "a field is not a number",
    -3: "a value is out of range",
    -4: "the frequency is not fitted",
    -5: "the unit's command buffer overflowed",
    -99: "the unit does not know the command",
}


def refusal_words(record: ErrorRecord, channel: str = "station") -> str:
    """A refusal as a sentence saying what to do about it (``channel`` is what the config calls
    a station)."""
    letter, args = record.command[:1], record.command[1:].split(",")
    if letter in "lOH" and record.code == -3 and args[0].strip():
        return (
            f"{channel} {args[0].strip()} is not connected on the unit: connect a sensor or remove it from {channel}s"
        )
    meaning = ERROR_MEANINGS.get(record.code, f"error {record.code}")
    advice = "remove it from init" if record.code == -99 else "check its values against the manual"
    return f"the unit refused {record.command!r} ({meaning}): {advice}"


@dataclass(frozen=True, slots=True)
class Command:
    """One command: its letter (or control code) and its comma-separated parameters."""

    letter: str
    args: tuple[str, ...] = ()


# ---------------------------------------------------------------------------------- commands


def encode_command(command: Command) -> bytes:
    """The bytes of ``command``: single-letter commands alone, the others ended by CR."""
    if command.letter in SINGLE_CHAR_COMMANDS and not command.args:
        return command.letter.encode("ascii")
    return (command.letter + ",".join(command.args) + "\r").encode("ascii")


def output_list_command(station: int, items: tuple[int, ...]) -> Command:
    return Command("O", (station_char(station), *(str(i) for i in items)))


def station_on_command(station: int, on: bool) -> Command:
    return Command("l", (station_char(station), "1" if on else "0"))


@dataclass
class CommandDecoder:
    """The unit's side: bytes from the host into commands (CR or LF ends a parameter command)."""

    _pending: list[str] = field(default_factory=list)

    def feed(self, data: bytes) -> list[Command]:
        commands: list[Command] = []
        for byte in data:
            char = chr(byte)
            if char in "\r\n":
                if self._pending:
                    text = "".join(self._pending)
                    self._pending.clear()
                    commands.append(Command(text[0], tuple(text[1:].split(",")) if text[1:] else ()))
            elif not self._pending and char in SINGLE_CHAR_COMMANDS:
                commands.append(Command(char))
            elif len(self._pending) < MAX_REPLY_BYTES:
                self._pending.append(char)
        return commands


# ------------------------------------------------------------------------------ pose records


def _format_field(value: float, width: int) -> bytes:
    if width == 7:
        return f"{value:7.2f}".encode("ascii")
    return f"{value:12.5E} ".encode("ascii")


def _format_cosine(value: float, width: int) -> bytes:
    return f"{value:7.4f}".encode("ascii") if width == 7 else _format_field(value, width)


def encode_pose(record: PoseRecord, fmt: RecordFormat) -> bytes:
    """The bytes of a pose record laid out by ``fmt`` (the simulator's half)."""
    out = bytearray(b"0" + station_char(record.station).encode() + record.error.encode("ascii"))
    for item in fmt.items:
        if item in _SEPARATORS:
            out += _SEPARATORS[item]
            continue
        if item in _STYLUS_ITEMS:
            out += b" 1" if record.stylus else b" 0"
            continue
        name, count, width = _VALUE_ITEMS[item]
        values = getattr(record, name)
        if values is None or len(values) != count:
            raise ValueError(f"record has no {name} for output-list item {item}")
        if fmt.binary:
            out += struct.pack(f"<{count}f", *values)
        elif name in {"position", "euler"}:
            out += b"".join(_format_field(v, width) for v in values)
        else:
            out += b"".join(_format_cosine(v, width) for v in values)
    return bytes(out)


def _parse_ascii(chunk: bytes) -> float:
    try:
        value = float(chunk)
    except ValueError:
        raise ProtocolError(f"field {chunk!r} is not a number") from None
    return value


def _plausible(values: tuple[float, ...], name: str) -> None:
    """Reject values no unit sends: NaN, infinities, and quaternions far from unit length.

    Garbage that happens to have a valid header and sentinel fails here instead of
    becoming a pose."""
    if math.isnan(sum(values)) or not (min(values) > -1e5 and max(values) < 1e5):
        raise ProtocolError(f"{name} {values} is not a plausible value")
    if name == "quaternion" and abs(values[0] ** 2 + values[1] ** 2 + values[2] ** 2 + values[3] ** 2 - 1.0) > 0.05:
        raise ProtocolError(f"quaternion {values} is not of unit length")


@dataclass(frozen=True, slots=True)
class _BinaryLayout:
    """One ``struct.Struct`` for a whole binary record body and what each field means."""

    body: struct.Struct
    fields: tuple[tuple[str, int, bytes | None], ...]  # (name, value count, fixed bytes or None)


@functools.cache
def _binary_layout(fmt: RecordFormat) -> _BinaryLayout:
    codes = ["<"]
    fields: list[tuple[str, int, bytes | None]] = []
    for item in fmt.items:
        if item in _SEPARATORS:
            codes.append(f"{len(_SEPARATORS[item])}s")
            fields.append(("separator", 1, _SEPARATORS[item]))
        elif item in _STYLUS_ITEMS:
            codes.append("2s")
            fields.append(("stylus", 1, b""))
        else:
            name, count, _ = _VALUE_ITEMS[item]
            codes.append(f"{count}f")
            fields.append((name, count, None))
    return _BinaryLayout(struct.Struct("".join(codes)), tuple(fields))


def _decode_values(buffer: bytes | bytearray, start: int, fmt: RecordFormat) -> dict[str, object]:
    values: dict[str, object] = {}
    if fmt.binary:
        layout = _binary_layout(fmt)
        raw = layout.body.unpack_from(buffer, start + 3)
        index = 0
        for name, count, fixed in layout.fields:
            if fixed is None:
                numbers = raw[index : index + count]
                _plausible(numbers, name)
                values[name] = numbers
            elif name == "stylus":
                if raw[index][1:] not in (b"0", b"1"):
                    raise ProtocolError("stylus flag is not 0 or 1")
                values["stylus"] = raw[index][1:] == b"1"
            elif raw[index] != fixed:
                raise ProtocolError("record separator missing")
            index += count
        return values
    pos = start + 3
    for item in fmt.items:
        if item in _SEPARATORS:
            expected = _SEPARATORS[item]
            if buffer[pos : pos + len(expected)] != expected:
                raise ProtocolError("record separator missing")
            pos += len(expected)
        elif item in _STYLUS_ITEMS:
            if buffer[pos + 1 : pos + 2] not in (b"0", b"1"):
                raise ProtocolError("stylus flag is not 0 or 1")
            values["stylus"] = buffer[pos + 1] == ord("1")
            pos += 2
        else:
            name, count, width = _VALUE_ITEMS[item]
            numbers = tuple(_parse_ascii(bytes(buffer[pos + i * width : pos + (i + 1) * width])) for i in range(count))
            pos += width * count
            _plausible(numbers, name)
            values[name] = numbers
    return values


def decode_pose(buffer: bytes | bytearray, start: int, fmt: RecordFormat) -> tuple[PoseRecord, int] | None:
    """Decode the pose record at ``start`` laid out by ``fmt``; None if incomplete."""
    end = start + fmt.length
    if len(buffer) < end:
        return None
    values = _decode_values(buffer, start, fmt)
    record = PoseRecord(_station_number(buffer[start + 1]), chr(buffer[start + 2]), **values)  # type: ignore[arg-type]
    return record, end


# ----------------------------------------------------------------------------- reply records


def encode_status(record: StatusRecord) -> bytes:
    text = (
        f"2{station_char(record.station)}S{record.flags:03X}{record.bit_error:3.3s} F3"
        f"{record.sensor_map:X}  {record.version:6.6s}{record.system_id:32.32s}"
    )
    return text.encode("ascii") + CRLF


def encode_station_state(record: StationStateRecord) -> bytes:
    states = "".join("1" if s else "0" for s in record.states)
    return f"2{station_char(record.station)}l{states}".encode("ascii") + CRLF


def encode_output_list(record: OutputListRecord) -> bytes:
    items = "".join(f"{i:2d}" for i in record.items)
    return f"2{station_char(record.station)}O{items}".encode("ascii") + CRLF


def encode_error(record: ErrorRecord) -> bytes:
    # "replace": the echoed command may hold line noise that is not ASCII.
    return f"2 E*ERROR*{record.command}*ERROR* EC{record.code}".encode("ascii", "replace") + CRLF


def encode_reply(record: StatusRecord | StationStateRecord | OutputListRecord | ErrorRecord) -> bytes:
    if isinstance(record, StatusRecord):
        return encode_status(record)
    if isinstance(record, StationStateRecord):
        return encode_station_state(record)
    if isinstance(record, OutputListRecord):
        return encode_output_list(record)
    return encode_error(record)


def _decode_reply(line: bytes) -> Record:
    kind = chr(line[2])
    body = line[3:-2]
    try:
        text = body.decode("ascii")
    except UnicodeDecodeError:
        raise ProtocolError("reply record is not ASCII") from None
    if kind == "E" and line[1] == ord(" "):
        command, _, code = text.removeprefix("*ERROR*").partition("*ERROR* EC")
        try:
            return ErrorRecord(command, int(code.split()[0]) if code.strip() else 0)
        except ValueError:
            raise ProtocolError(f"error record code {code!r} is not a number") from None
    station = _station_number(line[1])
    if kind == "S":
        if len(line) not in (STATUS_LENGTH, STATUS_LENGTH - 1):
            raise ProtocolError(f"status record of {len(line)} bytes")
        try:
            flags = int(text[0:3], 16)
            sensor_map = int(text[9], 16)
        except ValueError:
            raise ProtocolError("status flags are not hex") from None
        return StatusRecord(station, flags, text[3:6], sensor_map, text[12:18], text[18:].rstrip())
    if kind == "l":
        if not text or any(c not in "01" for c in text):
            raise ProtocolError(f"station states {text!r} are not 0/1")
        return StationStateRecord(station, tuple(c == "1" for c in text))
    if kind == "O":
        try:
            items = tuple(int(text[i : i + 2]) for i in range(0, len(text), 2))
        except ValueError:
            raise ProtocolError(f"output list {text!r} is not numbers") from None
        return OutputListRecord(station, items)
    raise ProtocolError(f"unknown reply record type {kind!r}")


# ---------------------------------------------------------------------------------- decoder

_STATION_OF_BYTE = {ord(c): i + 1 for i, c in enumerate(STATION_CHARS)}
_ERROR_BYTES = frozenset(b" ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz")
_POSE_FIELDS = PoseRecord._fields[2:]  # the fields after station and error, in order


@dataclass(frozen=True)
class _BurstLayout:
    """Consecutive binary records of one layout, unpacked by one ``struct`` call for the burst.

    It applies the checks ``decode_one`` does to each record in turn and stops at the first that
    fails them, which then goes the one-byte-at-a-time way (and resyncs there). A plain loop over
    ``iter_unpack`` beats numpy here: a burst is a few to sixteen records, where numpy's per-call
    overhead outweighs its arithmetic (a 4-station cycle in 8 µs rather than 35, sixteen stations
    in 29 µs rather than 32, and far less on a cold cache between frames).
    """

    record: struct.Struct  # header and body of one record
    floats: Callable[[tuple[Any, ...]], tuple[float, ...]]  # every number of an unpacked record
    values: tuple[tuple[int, int, int], ...]  # per value field: its PoseRecord slot, start and end
    quaternion: int | None  # where the quaternion starts in the unpacked record
    separators: tuple[tuple[int, bytes], ...]  # where each separator is, and its bytes
    stylus: int | None  # where the stylus field is

    @classmethod
    @functools.cache
    def of(cls, fmt: RecordFormat) -> _BurstLayout:
        body = _binary_layout(fmt)
        values: list[tuple[int, int, int]] = []
        separators: list[tuple[int, bytes]] = []
        quaternion = stylus = None
        index = 1  # after the three header bytes
        for name, count, fixed in body.fields:
            if fixed is None:
                values.append((_POSE_FIELDS.index(name), index, index + count))
                quaternion = index if name == "quaternion" else quaternion
            elif fixed:
                separators.append((index, fixed))
            else:
                stylus = index
            index += count
        numbers = [i for _, first, end in values for i in range(first, end)]
        floats = operator.itemgetter(*numbers) if len(numbers) > 1 else lambda raw: tuple(raw[i] for i in numbers)
        record = struct.Struct("<3s" + body.body.format.lstrip("<"))
        return cls(record, floats, tuple(values), quaternion, tuple(separators), stylus)

    @property
    def length(self) -> int:
        return self.record.size

    def decode(self, data: bytes, start: int) -> tuple[list[Record], int] | None:
        records: list[Record] = []
        for raw in self.record.iter_unpack(data):
            record = self._checked(raw)
            if record is None:
                break
            records.append(record)
        if not records:
            return None
        return records, start + len(records) * self.length

    def _checked(self, raw: tuple[Any, ...]) -> PoseRecord | None:
        """The record of one unpacked ``raw`` tuple, or None when a check fails."""
        head = raw[0]
        station = _STATION_OF_BYTE.get(head[1])
        if head[0] != 0x30 or station is None or head[2] not in _ERROR_BYTES:
            return None
        for index, expected in self.separators:
            if raw[index] != expected:
                return None
        numbers = self.floats(raw)
        if numbers and (math.isnan(sum(numbers)) or not (min(numbers) > -1e5 and max(numbers) < 1e5)):
            return None  # as _plausible: no unit sends NaN, infinities or such magnitudes
        if self.quaternion is not None:
            w, x, y, z = raw[self.quaternion : self.quaternion + 4]
            if abs(w * w + x * x + y * y + z * z - 1.0) > 0.05:
                return None
        fields: list[Any] = [None] * len(_POSE_FIELDS)
        for slot, first, end in self.values:
            fields[slot] = raw[first:end]
        if self.stylus is not None:
            flag = raw[self.stylus][1:]
            if flag not in (b"0", b"1"):
                return None
            fields[-1] = flag == b"1"  # stylus is PoseRecord's last field
        return PoseRecord(station, chr(head[2]), *fields)


class RecordDecoder(DecoderBase[Record]):
    """The host's side: bytes from the unit into records, resyncing on garbage or torn records.

    ``formats`` says how each station's pose records are laid out (what the driver configured);
    stations not listed use ``default_format``.
    """

    def __init__(self, default_format: RecordFormat | None = None) -> None:
        super().__init__()
        self.default_format = default_format or RecordFormat()
        self.formats: dict[int, RecordFormat] = {}
        self._burst: _BurstLayout | None = None
        self.set_format(self.default_format)

    def format_for(self, station: int) -> RecordFormat:
        return self.formats.get(station, self.default_format)

    def set_format(self, fmt: RecordFormat, stations: list[int] | None = None) -> None:
        """Use ``fmt`` for ``stations`` (every station when None)."""
        if stations is None:
            self.default_format = fmt
            self.formats.clear()
        else:
            self.formats.update({s: fmt for s in stations})
        uniform = {self.default_format, *self.formats.values()}
        self._burst = _BurstLayout.of(fmt) if len(uniform) == 1 and fmt.binary else None

    def decode_run(self, buffer: bytes | bytearray, start: int) -> tuple[list[Record], int] | None:
        """A run of binary records (a cycle of every station, or the one record a unit sends per
        read) checked and unpacked at once."""
        burst = self._burst
        if burst is None or buffer[start] != 0x30:
            return None
        count = (len(buffer) - start) // burst.length
        if count < 1:
            return None
        return burst.decode(bytes(buffer[start : start + count * burst.length]), start)

    def decode_one(self, buffer: bytes | bytearray, start: int) -> tuple[Record, int] | None:
        kind = buffer[start]
        if kind == ord("0"):
            if len(buffer) < start + 3:
                return None
            station = _station_number(buffer[start + 1])
            error = buffer[start + 2]
            if not (error == 0x20 or chr(error).isalpha()):
                raise ProtocolError(f"error byte {error:#04x} is neither a space nor a letter")
            return decode_pose(buffer, start, self.format_for(station))
        if kind == ord("2"):
            end = buffer.find(CRLF, start)
            if end < 0:
                if len(buffer) - start > MAX_REPLY_BYTES:
                    raise ProtocolError("reply record without an end")
                if len(buffer) > start + 1 and buffer[start + 1] != 0x20:
                    _station_number(buffer[start + 1])
                return None
            line = bytes(buffer[start : end + 2])
            if len(line) < 5:
                raise ProtocolError("reply record too short")
            return _decode_reply(line), end + 2
        raise ProtocolError(f"byte {kind:#04x} does not start a record")

"""The Polhemus Liberty/Patriot/Latus wire protocol, both directions; pure: no port, no clock, no thread.

The driver encodes commands and decodes frames; the simulator decodes commands and encodes
frames, with the same tables. Facts follow ``shared/reference/protocols.md`` §3: binary frames of
an 8-byte little-endian header (preamble ``LY``/``PA``/``LU``, binary station 1-16, initiating
command, error byte, reserved byte, payload size) and a payload laid out by the station's output
list; the ``^U0`` station map (detected and active bitmaps); WhoAmI (``^V``); commands ended by
CR except ``P``, case-insensitive, where ``C`` (either case) starts continuous output and ``P``
stops it. The same bytes run over RS-232 and over the USB units' bulk endpoints (vendor 0x0F44).
Values stay in the unit's units (inches or cm, degrees) and axes (Z down); the driver converts.

Where the reference leaves the format open, capd's choice is marked [inferred]: P&O frames carry
``'C'`` (continuous) or ``'P'`` (single) as the command byte; the binary WhoAmI payload is max
sensors (u8), tracker type (u8), 6 reserved bytes, then the unit's ASCII banner; a refused
command is answered by a frame carrying that command's letter, a non-zero error byte and an
ASCII message.
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from capd.drivers.wire import DecoderBase, SerialSettings
from capd.errors import ProtocolError

SERIAL_DEFAULTS = SerialSettings(baud=115200)  # the Liberty's and Patriot's factory RS-232 rate

PREAMBLES: dict[str, bytes] = {"liberty": b"LY", "patriot": b"PA", "latus": b"LU"}
MODEL_OF_PREAMBLE = {value: key for key, value in PREAMBLES.items()}
HEADER = struct.Struct("<2sBBBBH")  # preamble, station, command, error, reserved, payload size
HEADER_LENGTH = HEADER.size
MAX_STATIONS = 16
MAX_PAYLOAD = 1024
CRLF = b"\r\n"

# Polhemus USB identities (vendor 0x0F44) after the vendor's firmware download, and before it.
USB_VENDOR = 0x0F44
USB_PRODUCTS: dict[int, str] = {
    0xFF20: "Liberty HS",
    0xFF12: "Liberty",
    0xEF12: "Patriot",
    0xEF20: "Patriot HS",
    0xCF01: "G4",
}
USB_NEEDS_FIRMWARE: dict[int, str] = {0xFF21: "Liberty HS", 0xFF11: "Liberty", 0xEF11: "Patriot", 0xEF21: "Patriot HS"}
USB_EP_IN, USB_EP_OUT = 0x88, 0x04

# Output-list items (PDI numbering): item -> (record field, struct format of its values).
ITEM_SPACE, ITEM_CRLF = 0, 1
ITEM_POSITION, ITEM_POSITION_EXT, ITEM_EULER, ITEM_EULER_EXT = 2, 3, 4, 5
ITEM_MATRIX, ITEM_QUATERNION, ITEM_TIMESTAMP, ITEM_FRAME_COUNT = 6, 7, 8, 9
ITEM_STYLUS, ITEM_DISTORTION, ITEM_SYNC = 10, 11, 12
_VALUE_ITEMS: dict[int, tuple[str, str]] = {
    ITEM_POSITION: ("position", "3f"),
    ITEM_POSITION_EXT: ("position", "3f"),
    ITEM_EULER: ("euler", "3f"),
    ITEM_EULER_EXT: ("euler", "3f"),
    ITEM_MATRIX: ("matrix", "9f"),
    ITEM_QUATERNION: ("quaternion", "4f"),
    ITEM_TIMESTAMP: ("timestamp_ms", "I"),
    ITEM_FRAME_COUNT: ("frame_count", "I"),
    ITEM_STYLUS: ("stylus", "I"),
    ITEM_DISTORTION: ("distortion", "I"),
    ITEM_SYNC: ("sync", "I"),
}
_SEPARATORS = {ITEM_SPACE: b" ", ITEM_CRLF: CRLF}
_FLOAT_FIELDS = {"position", "euler", "matrix", "quaternion"}
DEFAULT_OUTPUT_LIST = (ITEM_POSITION, ITEM_EULER, ITEM_CRLF)

# Initiating-command bytes of the frames capd reads.
CMD_CONTINUOUS, CMD_SINGLE = ord("C"), ord("P")
CMD_STATION_MAP, CMD_WHOAMI = 0x15, 0x16  # ^U, ^V
PNO_COMMANDS = frozenset({CMD_CONTINUOUS, CMD_SINGLE, ord("c"), ord("p")})
STATION_MAP = "\x15"
WHOAMI = "\x16"
REINITIALIZE = "\x19"
_CONTROL_COMMANDS = frozenset({STATION_MAP, WHOAMI, REINITIALIZE})

# Error byte: 0 and a space both mean none; real-time errors are letters (source failure per
# axis, out of the motion box, BIT errors). Command errors (capd's simulator) [inferred].
NO_ERROR = frozenset({0x00, 0x20})
REALTIME_ERRORS = frozenset(b"abcdefgABCDEFGuI")
ERROR_INVALID_COMMAND, ERROR_INVALID_STATION, ERROR_INVALID_PARAMETER = 1, 2, 3
_COMMAND_ERRORS = frozenset({ERROR_INVALID_COMMAND, ERROR_INVALID_STATION, ERROR_INVALID_PARAMETER})
_MAX_PLAUSIBLE = 1e5

Vector3 = tuple[float, float, float]


def item_size(item: int) -> int:
    if item in _SEPARATORS:
        return len(_SEPARATORS[item])
    if item not in _VALUE_ITEMS:
        raise ValueError(f"output-list item {item} is not one capd reads")
    return struct.calcsize("<" + _VALUE_ITEMS[item][1])


def check_output_list(items: tuple[int, ...]) -> None:
    """Raise ``ValueError`` for an output list capd cannot read (unknown or repeated values)."""
    names = [_VALUE_ITEMS[i][0] for i in items if i in _VALUE_ITEMS]
    for item in items:
        item_size(item)
    if len(names) != len(set(names)):
        raise ValueError(f"output list {items} names a value twice")


def listed_fields(items: tuple[int, ...]) -> list[str]:
    """The ``PnoRecord`` fields output list ``items`` carries, in its order."""
    return [_VALUE_ITEMS[item][0] for item in items if item in _VALUE_ITEMS]


class PnoRecord(NamedTuple):
    """One station's position-and-orientation frame, in the unit's units and axes.

    A named tuple rather than a frozen dataclass: a Liberty HS sends 3840 of these a second and
    a frozen dataclass costs several times more to build."""

    station: int
    preamble: bytes = PREAMBLES["liberty"]
    command: int = CMD_CONTINUOUS
    error: int = 0
    position: Vector3 | None = None
    euler: Vector3 | None = None  # azimuth, elevation, roll (degrees)
    matrix: tuple[float, ...] | None = None  # 9 direction cosines, as the unit sends them
    quaternion: tuple[float, float, float, float] | None = None  # w, x, y, z as on the wire
    timestamp_ms: int | None = None
    frame_count: int | None = None
    stylus: int | None = None
    distortion: int | None = None
    sync: int | None = None

    @property
    def has_error(self) -> bool:
        return self.error not in NO_ERROR


@dataclass(frozen=True, slots=True)
class StationMapRecord:
    """The ``^U0`` reply: bitmaps of detected and active stations (bit 0 = station 1)."""

    detected: int
    active: int
    preamble: bytes = PREAMBLES["liberty"]
    station: int = 0

    @property
    def stations(self) -> list[int]:
        """The usable stations: detected and active."""
        both = self.detected & self.active
        return [s for s in range(1, MAX_STATIONS + 1) if both & (1 << (s - 1))]


@dataclass(frozen=True, slots=True)
class IdentityRecord:
    """The binary WhoAmI (``^V``) reply [inferred layout]: sensor count, type, banner text."""

    max_sensors: int
    tracker_type: int
    banner: str
    preamble: bytes = PREAMBLES["liberty"]
    station: int = 0


@dataclass(frozen=True, slots=True)
class ReplyRecord:
    """Any other frame: a refused command (error byte set) or a reply capd does not interpret."""

    station: int
    command: int
    error: int
    payload: bytes = b""
    preamble: bytes = PREAMBLES["liberty"]

    @property
    def message(self) -> str:
        return self.payload.decode("ascii", "replace").strip()


@dataclass(frozen=True, slots=True)
class PnoBlock:
    """A run of P&O frames in one output list, decoded at once (the decoder's burst path).

    ``rows`` is a structured array, one row per frame in arrival order, with the header's fields
    (``station``, ``command``, ``error``) and the output list's values under ``PnoRecord``'s
    field names (``position`` (n, 3), ``quaternion`` (n, 4) as float32, ``frame_count`` ...):
    the values the unit sent, as ``decode_one`` would give them one frame at a time."""

    preamble: bytes
    rows: npt.NDArray[np.void]

    def __len__(self) -> int:
        return len(self.rows)

    def record(self, index: int) -> PnoRecord:
        """Row ``index`` as the record ``decode_one`` gives for it."""
        row = self.rows[index]
        values: dict[str, object] = {}
        for name in self.rows.dtype.names or ():
            if name in _VALUE_FIELDS:
                value = row[name]
                values[name] = tuple(float(v) for v in value) if value.shape else int(value)
        return PnoRecord(int(row["station"]), self.preamble, int(row["command"]), int(row["error"]), **values)  # type: ignore[arg-type]


Record = PnoRecord | StationMapRecord | IdentityRecord | ReplyRecord
Decoded = Record | PnoBlock  # what the decoder gives: records, and with ``bursts`` blocks of them


# ---------------------------------------------------------------------------------- commands


@dataclass(frozen=True, slots=True)
class Command:
    """One command: its letter (``@B`` for the two-letter USB ones, a control code for ^U/^V/^Y)
    and its parameters (the first follows the letter directly, the rest after commas)."""

    letter: str
    args: tuple[str, ...] = ()


def encode_command(command: Command) -> bytes:
    """The bytes of ``command``: ``P`` alone, everything else ended by CR."""
    if command.letter.upper() == "P" and not command.args:
        return b"P"
    return (command.letter + ",".join(command.args) + "\r").encode("ascii")


def output_list_command(station: int | None, items: tuple[int, ...]) -> Command:
    """``O<st>,<items>`` (``station`` None means every station, ``*``)."""
    return Command("O", ("*" if station is None else str(station), *(str(i) for i in items)))


def hemisphere_command(station: int | None, vector: Vector3) -> Command:
    return Command("H", ("*" if station is None else str(station), *(f"{v:g}" for v in vector)))


def _parse_command(text: str) -> Command | None:
    if not text:
        return None
    width = 2 if text[0] == "@" and len(text) > 1 else 1
    letter = text[:width]
    letter = letter.upper() if letter.isascii() else letter  # "ÿ".upper() leaves the byte range
    rest = text[width:]
    return Command(letter, tuple(rest.split(",")) if rest else ())


@dataclass
class CommandDecoder:
    """The unit's side: host bytes into commands. CR or LF ends a command; ``P`` needs none."""

    max_length: int = 254
    _pending: list[str] = field(default_factory=list)

    def feed(self, data: bytes) -> list[Command]:
        commands: list[Command] = []
        for byte in data:
            char = chr(byte)
            if char in "\r\n":
                command = _parse_command("".join(self._pending))
                self._pending.clear()
                if command is not None:
                    commands.append(command)
            elif not self._pending and char in "Pp":
                commands.append(Command("P"))
            elif len(self._pending) < self.max_length:
                self._pending.append(char)
        return commands


# ------------------------------------------------------------------------------------ frames


def _header(preamble: bytes, station: int, command: int, error: int, size: int) -> bytes:
    return HEADER.pack(preamble, station, command, error, 0, size)


def encode_pno(record: PnoRecord, items: tuple[int, ...]) -> bytes:
    """The frame of ``record`` laid out by output list ``items`` (the simulator's half)."""
    body = bytearray()
    for item in items:
        if item in _SEPARATORS:
            body += _SEPARATORS[item]
            continue
        name, fmt = _VALUE_ITEMS[item]
        value = getattr(record, name)
        if value is None:
            raise ValueError(f"record has no {name} for output-list item {item}")
        body += struct.pack("<" + fmt, *(value if isinstance(value, tuple) else (value,)))
    return _header(record.preamble, record.station, record.command, record.error, len(body)) + body


def encode_station_map(record: StationMapRecord) -> bytes:
    body = struct.pack("<HH", record.detected, record.active)
    return _header(record.preamble, record.station, CMD_STATION_MAP, 0, len(body)) + body


def encode_identity(record: IdentityRecord) -> bytes:
    body = bytes([record.max_sensors, record.tracker_type]) + bytes(6) + record.banner.encode("ascii")
    return _header(record.preamble, record.station, CMD_WHOAMI, 0, len(body)) + body


def encode_reply(record: ReplyRecord) -> bytes:
    return _header(record.preamble, record.station, record.command, record.error, len(record.payload)) + (
        record.payload
    )


def encode_record(record: Record, items: tuple[int, ...] = DEFAULT_OUTPUT_LIST) -> bytes:
    """Any record's frame; ``items`` lays out P&O frames."""
    if isinstance(record, PnoRecord):
        return encode_pno(record, items)
    if isinstance(record, StationMapRecord):
        return encode_station_map(record)
    if isinstance(record, IdentityRecord):
        return encode_identity(record)
    return encode_reply(record)


def encode_pno_frames(
    preamble: bytes,
    stations: npt.NDArray[np.integer[Any]],
    command: int,
    values: Mapping[str, npt.ArrayLike],
    items: tuple[int, ...],
) -> npt.NDArray[np.uint8]:
    """Many P&O frames in one pass, each the bytes ``encode_pno`` gives for it (the simulator's
    half, for a whole cycle or batch of cycles): one frame per element of ``stations`` (any
    shape), laid out by ``items``, as rows of bytes (``stations.shape`` + (frame size,)).
    ``values`` holds each value the list names under ``PnoRecord``'s field names, broadcast
    against ``stations`` (position (..., 3), timestamp_ms (...), ...); the error byte is 0."""
    dtype, separators = _frame_dtype(items)
    frames = np.zeros(stations.shape, dtype)
    frames["preamble"] = np.frombuffer(preamble, "<u2")[0]
    frames["station"] = stations
    frames["command"] = command
    frames["size"] = dtype.itemsize - HEADER_LENGTH
    for name, expected in separators:
        frames[name] = expected
    for item in items:
        if item in _VALUE_ITEMS:
            name = _VALUE_ITEMS[item][0]
            if name not in values:
                raise ValueError(f"no {name} given for output-list item {item}")
            frames[name] = values[name]
    return frames.view(np.uint8).reshape(*stations.shape, dtype.itemsize)


_RECORD_FIELDS = PnoRecord._fields
_VALUE_FIELDS = _RECORD_FIELDS[4:]  # position ... sync, after station, preamble, command, error


HEADER_FIELDS = 6  # the values HEADER unpacks to
_ERROR_CODES = NO_ERROR | REALTIME_ERRORS
_PNO_COMMAND = np.zeros(256, dtype=bool)
_PNO_COMMAND[list(PNO_COMMANDS)] = True
_PNO_ERROR = np.zeros(256, dtype=bool)
_PNO_ERROR[list(NO_ERROR | REALTIME_ERRORS)] = True
BURST_MIN = 16  # fewer frames than this in a read cost less one at a time than as arrays (bench/decode.py)


def _frame_dtype(items: tuple[int, ...]) -> tuple[np.dtype[np.void], list[tuple[str, npt.NDArray[np.uint8]]]]:
    """A whole P&O frame in output list ``items`` as one numpy record (header, then values under
    ``PnoRecord``'s names), and the separators' fields with the bytes each must hold."""
    fields: list[tuple[str, str] | tuple[str, str, tuple[int]]] = [
        ("preamble", "<u2"),  # the two preamble letters, read as _preamble_codes has them
        ("station", "u1"),
        ("command", "u1"),
        ("error", "u1"),
        ("reserved", "u1"),
        ("size", "<u2"),
    ]
    separators = []
    for index, item in enumerate(items):
        if item in _SEPARATORS:
            name = f"separator{index}"
            fields.append((name, "u1", (len(_SEPARATORS[item]),)))
            separators.append((name, np.frombuffer(_SEPARATORS[item], dtype=np.uint8)))
            continue
        name, fmt = _VALUE_ITEMS[item]
        if name in _FLOAT_FIELDS:
            fields.append((name, "<f4", (struct.calcsize("<" + fmt) // 4,)))
        else:
            fields.append((name, "<u4"))
    return np.dtype(fields), separators


class _Layout:
    """One output list compiled for decoding: one struct for the whole payload and where each
    value lands among the record's fields."""

    def __init__(self, items: tuple[int, ...]) -> None:
        check_output_list(items)
        fmt = "<"
        self.values: list[tuple[int, slice | int]] = []  # (record value index, where in the unpacked tuple)
        self.ranged: list[slice] = []  # float values to range-check (the quaternion has its own check)
        self.separators: list[tuple[int, bytes]] = []  # (index in the unpacked tuple, expected bytes)
        self.quaternion: slice | None = None
        index = 0
        for item in items:
            if item in _SEPARATORS:
                fmt += f"{len(_SEPARATORS[item])}s"
                self.separators.append((index, _SEPARATORS[item]))
                index += 1
                continue
            name, item_fmt = _VALUE_ITEMS[item]
            fmt += item_fmt
            if name in _FLOAT_FIELDS:
                where = slice(index, index + struct.calcsize("<" + item_fmt) // 4)
                self.values.append((_VALUE_FIELDS.index(name), where))
                if name == "quaternion":
                    self.quaternion = where
                else:
                    self.ranged.append(where)
                index = where.stop
            else:
                self.values.append((_VALUE_FIELDS.index(name), index))
                index += 1
        self.items = items
        self.struct = struct.Struct(fmt)
        self.size = self.struct.size
        self.frame_struct = struct.Struct(HEADER.format + fmt[1:])  # header and payload in one
        # Every value field of a record, in PnoRecord's order, picked from the unpacked payload
        # with a None put after it (for the fields this list does not carry) in one C call.
        absent = index
        places: dict[int, slice | int] = dict(self.values)
        self._arrange = operator.itemgetter(*(places.get(k, absent) for k in range(len(_VALUE_FIELDS))))
        self.dtype, self._separator_fields = _frame_dtype(items)
        self._ranged_fields = [n for n in self.dtype.names or () if n in _FLOAT_FIELDS and n != "quaternion"]

    def accepted(self, rows: npt.NDArray[np.void]) -> int:
        """How many of ``rows`` (whole frames laid out by ``dtype``), from the first, are P&O
        frames in this list that ``decode`` would accept, all with the first one's preamble."""
        ok = _PNO_COMMAND[rows["command"]] & _PNO_ERROR[rows["error"]]
        ok &= (rows["preamble"] == rows["preamble"][0]) & (rows["size"] == self.size)
        stations = rows["station"]
        ok &= (stations >= 1) & (stations <= MAX_STATIONS)
        for name, expected in self._separator_fields:
            ok &= (rows[name] == expected).all(axis=1)
        for name in self._ranged_fields:
            ok &= (np.abs(rows[name]) < _MAX_PLAUSIBLE).all(axis=1)  # NaN fails this too
        if self.quaternion is not None:
            q = rows["quaternion"].astype(np.float64)
            w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
            ok &= np.abs(w * w + x * x + y * y + z * z - 1.0) <= 0.05
        refused = np.flatnonzero(~ok)
        return int(refused[0]) if refused.size else len(rows)

    def decode(self, buffer: bytes | bytearray, start: int, header: tuple[bytes, int, int, int, int, int]) -> PnoRecord:
        numbers = self.struct.unpack_from(buffer, start + HEADER_LENGTH)
        problem = self._problem(numbers)
        if problem is not None:
            raise ProtocolError(problem)
        preamble, station, command, error, _, _ = header
        return self._record(station, preamble, command, error, numbers)

    def records(self, frames: bytes | bytearray, preambles: frozenset[bytes]) -> list[PnoRecord]:
        """The P&O frames ``frames`` (whole frames in this list) begin with, unpacked in one pass,
        up to the first that ``decode_one`` would not give as a P&O record: a read of a few frames
        (a Liberty's cycle) costs less so than a ``decode_one`` call for each."""
        records = []
        for raw in self.frame_struct.iter_unpack(frames):
            preamble, station, command, error, _, size = raw[:HEADER_FIELDS]
            numbers = raw[HEADER_FIELDS:]
            if (
                preamble not in preambles
                or not 1 <= station <= MAX_STATIONS
                or command not in PNO_COMMANDS
                or error not in _ERROR_CODES
                or size != self.size
                or self._problem(numbers) is not None
            ):
                break
            records.append(self._record(station, preamble, command, error, numbers))
        return records

    def _problem(self, numbers: tuple[Any, ...]) -> str | None:
        """What makes an unpacked payload one no unit sends, or None."""
        for index, expected in self.separators:
            if numbers[index] != expected:
                return "frame separator missing"
        for where in self.ranged:
            for value in numbers[where]:
                if not -_MAX_PLAUSIBLE < value < _MAX_PLAUSIBLE:  # NaN fails this too
                    return f"value {value} is not plausible"
        if self.quaternion is not None:
            w, x, y, z = numbers[self.quaternion]
            if not abs(w * w + x * x + y * y + z * z - 1.0) <= 0.05:  # written so that NaN fails
                return "quaternion is not of unit length"
        return None

    def _record(self, station: int, preamble: bytes, command: int, error: int, numbers: tuple[Any, ...]) -> PnoRecord:
        return PnoRecord(station, preamble, command, error, *self._arrange((*numbers, None)))


class RecordDecoder(DecoderBase[Decoded]):
    """The host's side: bytes into frames, resyncing on garbage, torn frames or size mismatches.

    ``preambles`` are the units accepted (every family's by default); ``set_output_list`` says
    which output list each station's frames follow (what the driver configured), ``default_list``
    covering the stations not named.
    """

    def __init__(
        self, preambles: frozenset[bytes] | None = None, default_list: tuple[int, ...] = DEFAULT_OUTPUT_LIST
    ) -> None:
        super().__init__()
        self.preambles = preambles or frozenset(PREAMBLES.values())
        self._first_bytes = frozenset(p[0] for p in self.preambles)
        self._preamble_codes = frozenset(p[0] | p[1] << 8 for p in self.preambles)
        self._default = _Layout(default_list)
        self._layouts: dict[int, _Layout] = {}
        # Runs of P&O frames come out as one ``PnoBlock`` (for a reader that takes arrays) rather
        # than one ``PnoRecord`` each; only while every station follows one output list.
        self.bursts = False

    def set_output_list(self, items: tuple[int, ...], stations: list[int] | None = None) -> None:
        """Expect ``items`` from ``stations`` (from every station when None)."""
        layout = _Layout(items)
        if stations is None:
            self._default = layout
            self._layouts.clear()
        else:
            self._layouts.update(dict.fromkeys(stations, layout))

    def decode_run(self, buffer: bytes | bytearray, start: int) -> tuple[list[Decoded], int] | None:
        """The whole P&O frames from ``start`` on, while every station follows one output list:
        with ``bursts`` and at least ``BURST_MIN`` of them, as one ``PnoBlock``; otherwise as
        records unpacked in one pass. The first frame a run cannot take goes to ``decode_one``."""
        if self._layouts:
            return None
        layout = self._default
        length = HEADER_LENGTH + layout.size
        count = (len(buffer) - start) // length
        if count < 1 or buffer[start] | buffer[start + 1] << 8 not in self._preamble_codes:
            return None
        # A copy, so that nothing keeps the decoder's buffer from being cut down after the feed.
        frames = bytes(buffer[start : start + count * length])
        if self.bursts and count >= BURST_MIN:
            rows = np.frombuffer(frames, dtype=layout.dtype)
            good = layout.accepted(rows)
            if good >= BURST_MIN:
                return [PnoBlock(frames[:2], rows[:good])], start + good * length
        records = layout.records(frames, self.preambles)
        return (list(records), start + len(records) * length) if records else None

    def decode_one(self, buffer: bytes | bytearray, start: int) -> tuple[Decoded, int] | None:
        if buffer[start] not in self._first_bytes:
            raise ProtocolError(f"byte {buffer[start]:#04x} does not start a frame")
        available = len(buffer) - start
        if available >= 2 and buffer[start] | buffer[start + 1] << 8 not in self._preamble_codes:
            raise ProtocolError("not a frame preamble")
        if available < HEADER_LENGTH:
            return None
        header: tuple[bytes, int, int, int, int, int] = HEADER.unpack_from(buffer, start)
        preamble, station, command, error, _, size = header
        if station > MAX_STATIONS:
            raise ProtocolError(f"station {station} is outside 0-{MAX_STATIONS}")
        end = start + HEADER_LENGTH + size
        if command in PNO_COMMANDS:
            if station == 0:
                raise ProtocolError("a P&O frame from station 0")
            if error not in NO_ERROR and error not in REALTIME_ERRORS:
                raise ProtocolError(f"error byte {error:#04x} is not a known code")
            layout = self._layouts.get(station, self._default)
            if size != layout.size:
                raise ProtocolError(f"frame of {size} bytes where the output list gives {layout.size}")
            if len(buffer) < end:
                return None
            return layout.decode(buffer, start, header), end
        if size > MAX_PAYLOAD:
            raise ProtocolError(f"payload size {size} is too large")
        if command == CMD_STATION_MAP:
            if size != 4:
                raise ProtocolError(f"station map of {size} bytes")
        elif command == CMD_WHOAMI:
            if size < 8:
                raise ProtocolError(f"WhoAmI reply of {size} bytes")
        elif not 0x20 < command < 0x7F or (error not in NO_ERROR and error not in _COMMAND_ERRORS):
            raise ProtocolError(f"command byte {command:#04x} with error {error:#04x} is no reply")
        if len(buffer) < end:
            return None
        body = bytes(buffer[start + HEADER_LENGTH : end])
        record: Record
        if command == CMD_STATION_MAP:
            detected, active = struct.unpack("<HH", body)
            record = StationMapRecord(detected, active, preamble, station)
        elif command == CMD_WHOAMI:
            try:
                banner = body[8:].decode("ascii")
            except UnicodeDecodeError:
                raise ProtocolError("WhoAmI banner is not ASCII") from None
            record = IdentityRecord(body[0], body[1], banner, preamble, station)
        else:
            record = ReplyRecord(station, command, error, body, preamble)
        return record, end

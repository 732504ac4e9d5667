"""The Polhemus Isotrak II (3SPACE binary) wire protocol, both directions; pure: no port, clock, thread.

Facts follow ``shared/reference/protocols.md`` §2. Commands are the FASTRAK's letters (``c``,
``C``, ``P``, ``F``/``f``, ``u``/``U``, ``O2,11``, ``S``, ``^Y``): driver and simulator use the
FASTRAK module's ``Command``, ``encode_command`` and ``CommandDecoder`` for them. The binary
record is 17 logical bytes (``'0'``, station ``'1'``/``'2'``, a status/stylus byte, then seven
little-endian int16: x, y, z, qw, qx, qy, qz) sent as 20 wire bytes in 7-in-8 packing: each group
of up to 7 bytes goes out with bit 7 cleared, followed by one byte holding the stripped high bits
(bit j = byte j). Wire byte 0 has bit 7 set as the sync mark and no other byte ever has. Position
full scale is 1.6632 m (65.48 in) per 32767 counts whatever ``u`` says [ambiguous in the
reference; VRPN's constant]; quaternions are counts / 32767.

The 21-byte ``S`` reply's layout past its first byte is not in the reference; capd's [inferred]
layout is ``'2'``, station, ``'S'``, 3 hex flags (the FASTRAK's bits), 3-character BIT error, a
blank, a 6-character version, 3 blanks, CR LF.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from capd.drivers.fastrak.protocol import ModeFlags
from capd.drivers.wire import DecoderBase, SerialSettings
from capd.errors import ProtocolError

SERIAL_DEFAULTS = SerialSettings(baud=9600)  # the Isotrak II's factory rate

MAX_STATIONS = 2
WIRE_LENGTH = 20
LOGICAL_LENGTH = 17
STATUS_LENGTH = 21
SYNC_BIT = 0x80
METRES_PER_COUNT = 1.6632 / 32767
QUATERNION_PER_COUNT = 1.0 / 32767
STYLUS_PRESSED, STYLUS_RELEASED, NO_STYLUS = "@", "*", " "
_STATUS_BYTES = frozenset((STYLUS_PRESSED + STYLUS_RELEASED + NO_STYLUS).encode())
_WORDS = struct.Struct("<7h")
BINARY_OUTPUT_LIST = ("2", "11")  # position and quaternion, for every station: ``O2,11<CR>``
REINITIALIZE = "\x19"


@dataclass(frozen=True, slots=True)
class PoseRecord:
    """One binary record as raw counts (``scaled`` gives metres and a unit quaternion)."""

    station: int
    status: str = NO_STYLUS
    position: tuple[int, int, int] = (0, 0, 0)
    quaternion: tuple[int, int, int, int] = (32767, 0, 0, 0)  # w, x, y, z counts

    @property
    def stylus(self) -> bool | None:
        """True while the stylus button is pressed; None when the receiver has no stylus."""
        return None if self.status == NO_STYLUS else self.status == STYLUS_PRESSED


@dataclass(frozen=True, slots=True)
class StatusRecord(ModeFlags):
    """The 21-byte reply to ``S`` (capd's [inferred] layout)."""

    station: int
    flags: int
    bit_error: str = "   "
    version: str = "2.0"


Record = PoseRecord | StatusRecord


def pack_7in8(logical: bytes) -> bytes:
    """Wire bytes of ``logical`` bytes: groups of 7 with bit 7 cleared, each followed by its
    high bits; bit 7 of the first wire byte is then set as the sync mark."""
    out = bytearray()
    for group_start in range(0, len(logical), 7):
        group = logical[group_start : group_start + 7]
        high = 0
        for j, byte in enumerate(group):
            out.append(byte & 0x7F)
            if byte & 0x80:
                high |= 1 << j
        out.append(high)
    out[0] |= SYNC_BIT
    return bytes(out)


def unpack_7in8(wire: bytes | bytearray, start: int, logical_length: int) -> bytes:
    """The logical bytes of the packed record at ``start`` (sync bit cleared)."""
    out = bytearray()
    pos = start
    remaining = logical_length
    while remaining:
        count = min(7, remaining)
        high = wire[pos + count]
        for j in range(count):
            byte = wire[pos + j] & 0x7F
            out.append(byte | 0x80 if high & (1 << j) else byte)
        pos += count + 1
        remaining -= count
    return bytes(out)


def encode_pose(record: PoseRecord) -> bytes:
    logical = b"0" + str(record.station).encode() + record.status.encode("ascii")
    logical += _WORDS.pack(*record.position, *record.quaternion)
    return pack_7in8(logical)


def encode_status(record: StatusRecord) -> bytes:
    text = f"2{record.station}S{record.flags:03X}{record.bit_error:3.3s} {record.version:6.6s}   "
    return text.encode("ascii") + b"\r\n"


def encode_record(record: Record) -> bytes:
    return encode_pose(record) if isinstance(record, PoseRecord) else encode_status(record)


def _decode_pose(buffer: bytes | bytearray, start: int) -> tuple[PoseRecord, int] | None:
    end = start + WIRE_LENGTH
    available = min(len(buffer), end)
    for pos in range(start + 1, available):
        if buffer[pos] & SYNC_BIT:
            raise ProtocolError(f"sync bit set inside a record (byte {pos - start})")
    if len(buffer) < end:
        return None
    logical = unpack_7in8(buffer, start, LOGICAL_LENGTH)
    if logical[0] != ord("0"):
        raise ProtocolError(f"record type {logical[0]:#04x} is not '0'")
    if logical[1] not in b"12":
        raise ProtocolError(f"station byte {logical[1]:#04x} is not '1' or '2'")
    if logical[2] not in _STATUS_BYTES:
        raise ProtocolError(f"status byte {logical[2]:#04x} is not a stylus code")
    words = _WORDS.unpack_from(logical, 3)
    record = PoseRecord(logical[1] - ord("0"), chr(logical[2]), words[0:3], words[3:7])
    return record, end


def _decode_status(buffer: bytes | bytearray, start: int) -> tuple[StatusRecord, int] | None:
    available = len(buffer) - start
    if available >= 2 and buffer[start + 1] not in b"12":
        raise ProtocolError("status reply from no station")
    if available >= 3 and buffer[start + 2] != ord("S"):
        raise ProtocolError("reply record is not a status")
    for pos in range(start + 3, start + min(available, STATUS_LENGTH)):
        if buffer[pos] & SYNC_BIT:
            raise ProtocolError("a sync bit inside a status reply")
    if available < STATUS_LENGTH:
        return None
    line = bytes(buffer[start : start + STATUS_LENGTH])
    if line[-2:] != b"\r\n":
        raise ProtocolError("status reply does not end in CR LF")
    try:
        text = line[3:-2].decode("ascii")
        flags = int(text[0:3], 16)
    except (UnicodeDecodeError, ValueError):
        raise ProtocolError("status flags are not hex") from None
    return StatusRecord(line[1] - ord("0"), flags, text[3:6], text[7:13].rstrip()), start + STATUS_LENGTH


class RecordDecoder(DecoderBase[Record]):
    """The host's side: wire bytes into records; a stray sync bit restarts the record there."""

    def decode_one(self, buffer: bytes | bytearray, start: int) -> tuple[Record, int] | None:
        first = buffer[start]
        if first & SYNC_BIT:
            return _decode_pose(buffer, start)
        if first == ord("2"):
            return _decode_status(buffer, start)
        raise ProtocolError(f"byte {first:#04x} starts no record")


def scaled_position(record: PoseRecord) -> tuple[float, float, float]:
    """The record's position in metres, in the unit's axes."""
    x, y, z = record.position
    return (x * METRES_PER_COUNT, y * METRES_PER_COUNT, z * METRES_PER_COUNT)


def scaled_quaternion(record: PoseRecord) -> tuple[float, float, float, float]:
    """The record's quaternion (w, x, y, z), in the unit's axes, from counts."""
    w, x, y, z = record.quaternion
    return (w * QUATERNION_PER_COUNT, x * QUATERNION_PER_COUNT, y * QUATERNION_PER_COUNT, z * QUATERNION_PER_COUNT)


def counts_from_metres(value: float) -> int:
    """The nearest count for a position coordinate (clamped to the int16 range)."""
    return max(-32768, min(32767, round(value / METRES_PER_COUNT)))


def counts_from_unit(value: float) -> int:
    return max(-32768, min(32767, round(value / QUATERNION_PER_COUNT)))

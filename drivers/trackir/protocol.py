"""The TrackIR / SmartNav USB protocol (TIR4 and TIR5 v1/v2 framing); pure: no USB, no clock, no thread.

Facts follow ``shared/reference/protocols.md`` §6.1 (from linuxtrack). Commands are short bulk
OUT transfers; replies and frames are bulk IN transfers, one per read. A frame does not carry
blob centroids but run-length stripes (a line, the first and last pixel of a run of lit pixels,
and in the 8-byte TIR5 form the run's intensity sum and intensity-weighted x offset), which the
host joins into blobs with sub-pixel weighted centroids (``blobs.stripes_to_blobs``, compiled, so
beside this module rather than in it).

Layouts capd reads and writes:

* status reply ``07 20 00 FW CK CK CF``: firmware loaded (1), its 16-bit checksum, and the
  configuration state (1: the host must send ``20`` and poll; 2: ready);
* TIR5 frame: header ``counter 10 subtype check`` whose four bytes XOR to 0xAA, stripes, and a
  trailing 4-byte big-endian payload size (transfer length - 8). Subtype 5: 8-byte stripes read
  as one big-endian 64-bit value, from the top: hstart (10 bits), line (9), pixel count (10),
  x-sum (20: the sum over the run of (x - hstart) times intensity), sum (15: the intensity
  sum). Subtype 0: 4-byte TIR4 stripes ``line, hstart, hstop, flags`` (flag 0x20 line bit 8,
  0x80 hstart bit 8, 0x10 hstart bit 9, 0x40 hstop bit 8, 0x08 hstop bit 9), every lit pixel
  of weight 1;
* TIR4 packet (type 0x1C): byte 0 the packet length, 4-byte stripes from byte 2; a frame ends at
  an all-zero word or where the line number drops.

Firmware is never shipped nor uploaded: a camera that reports none loaded is refused.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from capd.errors import ProtocolError

VENDOR = 0x131D
PRODUCTS = {
    0x0150: "TrackIR 2", 0x0155: "TrackIR 3", 0x0156: "TrackIR 4", 0x0157: "TrackIR 5",
    0x0158: "TrackIR 5 v2", 0x0159: "TrackIR 5 v3", 0x0105: "SmartNav 3", 0x0106: "SmartNav 4",
}  # fmt: skip
OBFUSCATED_PRODUCTS = {0x0159}  # TIR5 v3 scrambles every command; capd does not speak it
EP_IN = 0x82
EP_OUT_TIR4_TIR5 = 0x01
EP_OUT_OLDER = 0x02  # TIR2, TIR3, SmartNav 3 and 4
WIDTH, HEIGHT = 640, 480  # TIR5 sensor

# Commands (host to camera)
VIDEO_ON = b"\x14\x00"
VIDEO_OFF = b"\x14\x01"
FIFO_FLUSH = b"\x12"
CAMERA_STOP = b"\x13"
FPGA_INIT = b"\x1b"
CONFIG_RELOAD = b"\x20"
GET_STATUS = b"\x1d"
GET_CONFIG = b"\x17"
COMMAND_LENGTHS = {0x14: 2, 0x12: 1, 0x13: 1, 0x1B: 1, 0x20: 1, 0x1D: 1, 0x17: 1, 0x10: 3}

PACKET_TIR5, PACKET_TIR4, PACKET_STATUS, PACKET_INFO, PACKET_NOP = 0x10, 0x1C, 0x20, 0x40, 0x7E
HEADER_XOR = 0xAA
SUBTYPE_STRIPES4, SUBTYPE_STRIPES8, SUBTYPE_VIDEO = 0, 5, 3
CONFIG_NEEDS_RELOAD, CONFIG_READY = 1, 2


def leds_command(leds: int, mask: int) -> bytes:
    """``10 <leds> <mask>``: set the LEDs in ``mask`` to the bits of ``leds``."""
    return bytes([0x10, leds & 0xFF, mask & 0xFF])


def firmware_checksum(blob: bytes) -> int:
    """linuxtrack's 16-bit firmware checksum (for comparing with the status reply only)."""
    total = 0
    for byte in blob:
        total = (total + byte) & 0xFFFF
        total ^= (byte << 4) & 0xFFFF
    return total


@dataclass(frozen=True, slots=True)
class Command:
    """A command as the camera reads it: its code and argument bytes."""

    code: int
    args: bytes = b""


def decode_command(data: bytes) -> Command:
    """One OUT transfer as a command; ``ProtocolError`` if it is none the camera knows."""
    if not data:
        raise ProtocolError("empty command")
    code = data[0]
    if code == 0x1C:  # firmware chunk: 1C <len <= 60> <bytes>
        if len(data) < 2 or data[1] > 60 or len(data) < 2 + data[1]:
            raise ProtocolError("bad firmware chunk")
        return Command(code, bytes(data[1 : 2 + data[1]]))
    length = COMMAND_LENGTHS.get(code)
    if length is None or len(data) < length:
        raise ProtocolError(f"unknown or short command {data.hex()}")
    return Command(code, bytes(data[1:length]))


@dataclass(frozen=True, slots=True)
class Status:
    firmware_loaded: bool
    checksum: int
    config_state: int


@dataclass(frozen=True, slots=True)
class Info:
    """The device information reply (type 0x40), kept raw."""

    payload: bytes


@dataclass(frozen=True, slots=True)
class Stripe:
    """One run of lit pixels: line, first and last pixel, x-sum and intensity sum (see module)."""

    line: int
    hstart: int
    hstop: int
    x_sum: int
    weight: int

    @classmethod
    def uniform(cls, line: int, hstart: int, hstop: int) -> Stripe:
        """A run whose pixels all weigh 1 (what a 4-byte stripe means)."""
        count = hstop - hstart + 1
        return cls(line, hstart, hstop, count * (count - 1) // 2, count)


StripeTable = npt.NDArray[np.int64]
"""Stripes as rows (N, 5): line, hstart, hstop, x-sum, weight (the live path keeps no objects)."""


def stripe_table(stripes: Sequence[Stripe]) -> StripeTable:
    table = np.array([(s.line, s.hstart, s.hstop, s.x_sum, s.weight) for s in stripes], dtype=np.int64)
    return table.reshape(-1, 5)


@dataclass(frozen=True, eq=False)
class Frame:
    """One camera frame: its packet counter, the stripe format it came in, and its stripes."""

    counter: int
    subtype: int
    table: StripeTable

    @classmethod
    def from_stripes(cls, counter: int, subtype: int, stripes: Sequence[Stripe]) -> Frame:
        return cls(counter, subtype, stripe_table(stripes))

    @property
    def stripes(self) -> tuple[Stripe, ...]:
        return tuple(Stripe(*row) for row in self.table.tolist())

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Frame):
            return NotImplemented
        same = (self.counter, self.subtype) == (other.counter, other.subtype)
        return same and np.array_equal(self.table, other.table)

    def __hash__(self) -> int:
        return hash((self.counter, self.subtype, self.table.tobytes()))


Packet = Status | Info | Frame


def encode_status(status: Status) -> bytes:
    return bytes(
        [
            7,
            PACKET_STATUS,
            0,
            1 if status.firmware_loaded else 0,
            *status.checksum.to_bytes(2, "big"),
            status.config_state,
        ]
    )


def _encode_stripe4(stripe: Stripe) -> bytes:
    if stripe.line == stripe.hstart == stripe.hstop == 0:
        raise ValueError("a one-pixel stripe at (0, 0) is the all-zero word that ends a TIR4 frame")
    flags = (
        (0x20 if stripe.line & 0x100 else 0)
        | (0x80 if stripe.hstart & 0x100 else 0)
        | (0x10 if stripe.hstart & 0x200 else 0)
        | (0x40 if stripe.hstop & 0x100 else 0)
        | (0x08 if stripe.hstop & 0x200 else 0)
    )
    return bytes([stripe.line & 0xFF, stripe.hstart & 0xFF, stripe.hstop & 0xFF, flags])


def _decode_stripe4(data: bytes | bytearray, offset: int) -> Stripe:
    line, hstart, hstop, flags = data[offset : offset + 4]
    line |= 0x100 if flags & 0x20 else 0
    hstart |= (0x100 if flags & 0x80 else 0) | (0x200 if flags & 0x10 else 0)
    hstop |= (0x100 if flags & 0x40 else 0) | (0x200 if flags & 0x08 else 0)
    if hstop < hstart:
        raise ProtocolError(f"stripe ends ({hstop}) before it starts ({hstart})")
    return Stripe.uniform(line, hstart, hstop)


def _encode_stripes8(table: StripeTable) -> bytes:
    if not len(table):
        return b""
    line, hstart, hstop, x_sum, weight = table.T
    fields = np.stack([hstart, line, hstop - hstart + 1, x_sum, weight], axis=1).astype(np.uint64)
    masks = np.array([0x3FF, 0x1FF, 0x3FF, 0xFFFFF, 0x7FFF], dtype=np.uint64)
    shifts = np.array([54, 45, 35, 15, 0], dtype=np.uint64)
    values = np.bitwise_or.reduce((fields & masks) << shifts, axis=1)
    packed: bytes = values.astype(">u8").tobytes()
    return packed


# The fields of an 8-byte stripe in a stripe table's column order: line, hstart, pixel count (made
# hstop once decoded), x-sum, weight; each as (shift, mask) of the big-endian 64-bit value.
_STRIPE8_SHIFTS = np.array([45, 54, 35, 15, 0], dtype=np.uint64)
_STRIPE8_MASKS = np.array([0x1FF, 0x3FF, 0x3FF, 0xFFFFF, 0x7FFF], dtype=np.uint64)


def _decode_stripes8(data: bytes | bytearray, start: int, size: int) -> StripeTable:
    values = np.frombuffer(data, dtype=">u8", count=size // 8, offset=start)
    fields = (values[:, None] >> _STRIPE8_SHIFTS) & _STRIPE8_MASKS
    if not fields[:, 2::2].all():  # pixel count and weight
        raise ProtocolError("stripe of zero pixels or zero intensity")
    table: StripeTable = fields.astype(np.int64)
    table[:, 2] += table[:, 1] - 1
    return table


def encode_frame(frame: Frame) -> bytes:
    """A TIR5 frame transfer (subtype 5 or 0); stripes in the order given (by line, as a camera)."""
    if frame.subtype == SUBTYPE_STRIPES8:
        payload = _encode_stripes8(frame.table)
    elif frame.subtype == SUBTYPE_STRIPES4:
        payload = b"".join(_encode_stripe4(s) for s in frame.stripes)
    else:
        raise ValueError(f"capd encodes stripe frames only, not subtype {frame.subtype}")
    return _tir5_header(frame.counter, frame.subtype) + payload + len(payload).to_bytes(4, "big")


def with_counter(transfer: bytes, counter: int) -> bytes:
    """The TIR5 frame ``transfer`` (from ``encode_frame``) numbered ``counter`` instead: a frame's
    stripes encoded once can be sent under each exposure's number (the header's check made again)."""
    return _tir5_header(counter, transfer[2]) + transfer[4:]


def _tir5_header(counter: int, subtype: int) -> bytes:
    counter &= 0xFF
    return bytes([counter, PACKET_TIR5, subtype, counter ^ PACKET_TIR5 ^ subtype ^ HEADER_XOR])


def decode_packet(data: bytes | bytearray) -> Packet | None:
    """One IN transfer; None for packets capd ignores (no-ops, raw video). ``ProtocolError`` for
    anything that is not a whole packet of the protocol."""
    if len(data) < 2:
        raise ProtocolError(f"transfer of {len(data)} bytes")
    kind = data[1]
    if kind == PACKET_TIR5:
        return _decode_tir5(data)
    if kind == PACKET_STATUS:
        if data[0] != 7 or len(data) < 7:
            raise ProtocolError(f"status reply of length {data[0]} ({len(data)} bytes)")
        return Status(data[3] == 1, int.from_bytes(data[4:6], "big"), data[6])
    if kind == PACKET_INFO:
        if data[0] > len(data) or data[0] < 2:
            raise ProtocolError("device info shorter than its length byte says")
        return Info(bytes(data[2 : data[0]]))
    if kind == PACKET_TIR4:
        return _decode_tir4(data)
    if kind == PACKET_NOP:
        return None
    raise ProtocolError(f"unknown packet type {kind:02x}")


def _decode_tir5(data: bytes | bytearray) -> Frame | None:
    if len(data) < 8:
        raise ProtocolError(f"TIR5 frame of {len(data)} bytes")
    if data[0] ^ data[1] ^ data[2] ^ data[3] != HEADER_XOR:
        raise ProtocolError("TIR5 frame header does not check (XOR != 0xAA)")
    size = int.from_bytes(data[-4:], "big")
    if size != len(data) - 8:
        raise ProtocolError(f"TIR5 frame says {size} payload bytes, carries {len(data) - 8}")
    subtype = data[2]
    if subtype == SUBTYPE_VIDEO:
        return None
    width = {SUBTYPE_STRIPES8: 8, SUBTYPE_STRIPES4: 4}.get(subtype)
    if width is None:
        raise ProtocolError(f"unknown TIR5 frame subtype {subtype}")
    if size % width:
        raise ProtocolError(f"TIR5 payload of {size} bytes is not whole {width}-byte stripes")
    if width == 8:
        return Frame(data[0], subtype, _decode_stripes8(data, 4, size))
    return Frame.from_stripes(data[0], subtype, [_decode_stripe4(data, 4 + i) for i in range(0, size, width)])


def _decode_tir4(data: bytes | bytearray) -> Frame:
    length = data[0]
    if length > len(data) or (length - 2) % 4:
        raise ProtocolError(f"TIR4 packet length {length} does not fit {len(data)} bytes")
    stripes: list[Stripe] = []
    for offset in range(2, length, 4):
        if data[offset : offset + 4] == b"\0\0\0\0":
            break
        stripe = _decode_stripe4(data, offset)
        if stripes and stripe.line < stripes[-1].line:
            break
        stripes.append(stripe)
    return Frame.from_stripes(0, SUBTYPE_STRIPES4, stripes)


class PacketDecoder:
    """Packets from whole USB transfers (one per ``feed``), counting what is not the protocol."""

    def __init__(self) -> None:
        self.garbage_bytes = 0
        self.resyncs = 0

    def feed(self, data: bytes) -> list[Packet]:
        try:
            packet = decode_packet(data)
        except ProtocolError:
            self.garbage_bytes += len(data)
            self.resyncs += 1
            return []
        return [] if packet is None else [packet]

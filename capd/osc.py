"""OSC 1.0 encoding for the hot path and a strict decoder for control packets; pure, no sockets.

Addresses and type tags never change for a given channel, so each message kind is a
``MessageTemplate``: its padded address, type-tag string and any leading constant strings (a
VMC bone name, a joint's Euler order) are encoded once, and per frame only the numbers are packed
with one ``struct.Struct``. The bytes are identical to python-osc's builders (a test proves it)
at a fraction of the cost (``bench/osc_encode.py`` prints the ratio).

``parse_packet`` reads what control clients send (messages and bundles of ``i f s b h d t T F N
I``); anything else raises ``ProtocolError``, so a malformed datagram is counted, never fatal.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Sequence

from capd.errors import ProtocolError

BUNDLE_TAG = b"#bundle\x00"
IMMEDIATELY = 1  # the OSC timetag meaning "now"
_NTP_UNIX_OFFSET_S = 2_208_988_800
_ARG_FORMATS = {"i": "i", "f": "f", "h": "q", "d": "d"}
_NO_BYTES_TAGS = frozenset("TFNI")
_ELEMENT_SIZE = struct.Struct(">i")
_BUNDLE_HEAD = struct.Struct(">8sQ")
BUNDLE_HEAD_SIZE = _BUNDLE_HEAD.size
_MAX_BUNDLE_DEPTH = 8

OscArgument = int | float | str | bytes | bool | None


def osc_string(text: str) -> bytes:
    """``text`` as an OSC string: UTF-8, NUL-terminated, padded with NULs to a multiple of 4."""
    raw = text.encode("utf-8")
    return raw + b"\x00" * (4 - len(raw) % 4)


def ntp_timetag(wall_ns: int) -> int:
    """The OSC (NTP 32.32 fixed point, from 1900) timetag of a Unix time in nanoseconds."""
    seconds, fraction_ns = divmod(wall_ns, 1_000_000_000)
    return ((seconds + _NTP_UNIX_OFFSET_S) << 32) | ((fraction_ns << 32) // 1_000_000_000)


class MessageTemplate:
    """One OSC address with fixed type tags: ``pack(*numbers)`` gives the message bytes.

    ``tags`` may start with one ``s`` per entry of ``strings`` (constant strings, encoded once
    into the prefix), then use ``i f h d`` (int32, float32, int64, float64) and ``T F N I`` (no
    bytes). Strings that change per frame go through ``message``.
    """

    __slots__ = ("address", "prefix", "struct", "tags")

    def __init__(self, address: str, tags: str, strings: Sequence[str] = ()) -> None:
        leading = "s" * len(strings)
        if not tags.startswith(leading):
            raise ValueError(f"type tags {tags!r} must start with {leading!r} for {len(strings)} constant strings")
        numeric = tags[len(strings) :]
        unknown = set(numeric) - set(_ARG_FORMATS) - _NO_BYTES_TAGS
        if unknown:
            raise ValueError(f"MessageTemplate cannot pack type tags {sorted(unknown)}")
        self.address = address
        self.tags = tags
        self.prefix = osc_string(address) + osc_string("," + tags) + b"".join(osc_string(s) for s in strings)
        self.struct = struct.Struct(">" + "".join(_ARG_FORMATS.get(t, "") for t in numeric))

    def pack(self, *args: float) -> bytes:
        return self.prefix + self.struct.pack(*args)

    @property
    def size(self) -> int:
        return len(self.prefix) + self.struct.size


def message(address: str, args: Sequence[int | float | str | bool]) -> bytes:
    """A message with any mix of int32, float32, string and boolean arguments (slow path)."""
    tags = ","
    body = bytearray()
    for arg in args:
        if isinstance(arg, bool):
            tags += "T" if arg else "F"
        elif isinstance(arg, int):
            tags += "i"
            body += struct.pack(">i", arg)
        elif isinstance(arg, float):
            tags += "f"
            body += struct.pack(">f", arg)
        else:
            tags += "s"
            body += osc_string(arg)
    return osc_string(address) + osc_string(tags) + bytes(body)


def bundle(timetag: int, elements: Iterable[bytes]) -> bytes:
    """One bundle holding ``elements`` (messages or bundles), each behind its int32 size."""
    parts = [_BUNDLE_HEAD.pack(BUNDLE_TAG, timetag)]
    for element in elements:
        parts.append(_ELEMENT_SIZE.pack(len(element)))
        parts.append(element)
    return b"".join(parts)


def split_into_bundles(timetag: int, messages: Sequence[bytes], max_payload: int) -> list[bytes]:
    """Pack whole messages greedily into bundles of at most ``max_payload`` bytes, in order.

    A message is never split; one too large for any bundle raises ``ValueError`` (the payload
    limit is a configuration error, found when the output starts)."""
    datagrams: list[bytes] = []
    head = _BUNDLE_HEAD.pack(BUNDLE_TAG, timetag)
    parts = [head]
    size = _BUNDLE_HEAD.size
    pack_size = _ELEMENT_SIZE.pack
    for msg in messages:
        element_size = 4 + len(msg)
        if size + element_size > max_payload:
            if _BUNDLE_HEAD.size + element_size > max_payload:
                raise ValueError(f"an OSC message of {len(msg)} bytes cannot fit a {max_payload}-byte payload")
            datagrams.append(b"".join(parts))
            parts, size = [head], _BUNDLE_HEAD.size
        parts.append(pack_size(len(msg)))
        parts.append(msg)
        size += element_size
    if len(parts) > 1:
        datagrams.append(b"".join(parts))
    return datagrams


# ------------------------------------------------------------------------------ decoding


def _read_string(data: bytes, start: int) -> tuple[str, int]:
    end = data.find(b"\x00", start)
    if end < 0:
        raise ProtocolError("an OSC string without its terminating NUL")
    padded_end = end + 4 - (end - start) % 4
    if padded_end > len(data):
        raise ProtocolError("an OSC string runs past the end of the packet")
    try:
        return data[start:end].decode("utf-8"), padded_end
    except UnicodeDecodeError as exc:
        raise ProtocolError(f"an OSC string that is not UTF-8: {exc.reason}") from None


_FIXED_SIZE = {"i": (">i", 4), "f": (">f", 4), "h": (">q", 8), "d": (">d", 8), "t": (">Q", 8)}
_NO_BYTES_VALUES: dict[str, OscArgument] = {"T": True, "F": False, "N": None, "I": None}


def parse_message(data: bytes) -> tuple[str, list[OscArgument]]:
    """One OSC message: its address and arguments; ``ProtocolError`` when it is not one."""
    if not data.startswith(b"/"):
        raise ProtocolError("an OSC message must start with an address beginning with '/'")
    address, offset = _read_string(data, 0)
    if offset == len(data):
        return address, []  # OSC 1.0 allows a message without a type-tag string
    tags, offset = _read_string(data, offset)
    if not tags.startswith(","):
        raise ProtocolError("the type-tag string must start with ','")
    args: list[OscArgument] = []
    for tag in tags[1:]:
        if tag in _FIXED_SIZE:
            fmt, size = _FIXED_SIZE[tag]
            if offset + size > len(data):
                raise ProtocolError(f"argument {tag!r} runs past the end of the packet")
            args.append(struct.unpack_from(fmt, data, offset)[0])
            offset += size
        elif tag == "s":
            text, offset = _read_string(data, offset)
            args.append(text)
        elif tag == "b":
            if offset + 4 > len(data):
                raise ProtocolError("a blob size runs past the end of the packet")
            (size,) = struct.unpack_from(">i", data, offset)
            end = offset + 4 + size
            if size < 0 or end > len(data):
                raise ProtocolError("a blob runs past the end of the packet")
            args.append(data[offset + 4 : end])
            offset = end + (-size) % 4
        elif tag in _NO_BYTES_VALUES:
            args.append(_NO_BYTES_VALUES[tag])
        else:
            raise ProtocolError(f"unsupported OSC type tag {tag!r}")
    if offset != len(data):
        raise ProtocolError(f"{len(data) - offset} bytes after the last argument")
    return address, args


def parse_packet(data: bytes, depth: int = 0) -> list[tuple[str, list[OscArgument]]]:
    """Every message in a packet (a message, or a bundle of messages and bundles), in order."""
    if not data.startswith(BUNDLE_TAG):
        return [parse_message(data)]
    if depth >= _MAX_BUNDLE_DEPTH:
        raise ProtocolError(f"bundles nested deeper than {_MAX_BUNDLE_DEPTH}")
    if len(data) < _BUNDLE_HEAD.size:
        raise ProtocolError("a bundle shorter than its header")
    messages: list[tuple[str, list[OscArgument]]] = []
    offset = _BUNDLE_HEAD.size
    while offset < len(data):
        if offset + 4 > len(data):
            raise ProtocolError("a bundle element size runs past the end of the packet")
        (size,) = _ELEMENT_SIZE.unpack_from(data, offset)
        end = offset + 4 + size
        if size <= 0 or size % 4 or end > len(data):
            raise ProtocolError(f"a bundle element of {size} bytes does not fit the packet")
        messages.extend(parse_packet(data[offset + 4 : end], depth + 1))
        offset = end
    return messages

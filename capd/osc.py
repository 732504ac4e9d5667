"""OSC 1.0 encoding for the hot path: messages from precomputed prefixes, bundles split to a
payload limit; pure, no sockets. Decoding is python-osc's job (the tests' reference decoder).

Addresses and type tags never change for a given channel, so each message kind is a
``MessageTemplate``: its padded address and type-tag string are encoded once, and per frame only
the arguments are packed with one ``struct.Struct``. The bytes are identical to python-osc's
builders (a test proves it) at a fraction of the cost (``bench/osc_encode.py`` prints the ratio).
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Sequence

BUNDLE_TAG = b"#bundle\x00"
IMMEDIATELY = 1  # the OSC timetag meaning "now"
_NTP_UNIX_OFFSET_S = 2_208_988_800
_ARG_FORMATS = {"i": "i", "f": "f", "h": "q", "d": "d"}
_NO_BYTES_TAGS = frozenset("TFNI")
_ELEMENT_SIZE = struct.Struct(">i")
_BUNDLE_HEAD = struct.Struct(">8sQ")


def osc_string(text: str) -> bytes:
    """``text`` as an OSC string: UTF-8, NUL-terminated, padded with NULs to a multiple of 4."""
    raw = text.encode("utf-8")
    return raw + b"\x00" * (4 - len(raw) % 4)


def ntp_timetag(wall_ns: int) -> int:
    """The OSC (NTP 32.32 fixed point, from 1900) timetag of a Unix time in nanoseconds."""
    seconds, fraction_ns = divmod(wall_ns, 1_000_000_000)
    return ((seconds + _NTP_UNIX_OFFSET_S) << 32) | ((fraction_ns << 32) // 1_000_000_000)


class MessageTemplate:
    """One OSC address with fixed numeric type tags: ``pack(*args)`` gives the message bytes.

    ``tags`` may use ``i f h d`` (int32, float32, int64, float64) and ``T F N I`` (no bytes).
    Strings are not supported here: they vary in length, so they go through ``message``.
    """

    __slots__ = ("address", "prefix", "struct", "tags")

    def __init__(self, address: str, tags: str) -> None:
        unknown = set(tags) - set(_ARG_FORMATS) - _NO_BYTES_TAGS
        if unknown:
            raise ValueError(f"MessageTemplate cannot pack type tags {sorted(unknown)}")
        self.address = address
        self.tags = tags
        self.prefix = osc_string(address) + osc_string("," + tags)
        self.struct = struct.Struct(">" + "".join(_ARG_FORMATS.get(t, "") for t in tags))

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
    current: list[bytes] = []
    size = _BUNDLE_HEAD.size
    for msg in messages:
        element_size = 4 + len(msg)
        if _BUNDLE_HEAD.size + element_size > max_payload:
            raise ValueError(f"an OSC message of {len(msg)} bytes cannot fit a {max_payload}-byte payload")
        if size + element_size > max_payload:
            datagrams.append(bundle(timetag, current))
            current, size = [], _BUNDLE_HEAD.size
        current.append(msg)
        size += element_size
    if current:
        datagrams.append(bundle(timetag, current))
    return datagrams

"""What every pure protocol module builds on: the decoder base and serial line settings.

It imports only the standard library and capd's error types: no port, no clock, no thread (the
layering test holds it, and every protocol module, to that). The device lifecycle that feeds
these decoders from a link is ``capd.drivers.lifecycle``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar, Generic, Literal, Protocol, TypeVar

from capd.errors import ProtocolError

R_co = TypeVar("R_co", covariant=True)
R = TypeVar("R")


@dataclass(frozen=True, slots=True)
class SerialSettings:
    """Serial line settings; a family's defaults are its unit's factory settings."""

    baud: int = 115200
    bytesize: Literal[7, 8] = 8
    parity: Literal["N", "E", "O"] = "N"
    stopbits: Literal[1, 2] = 1
    rtscts: bool = False


class Decoder(Protocol[R_co]):
    """A family's streaming record decoder: bytes in, records out, resyncing on garbage."""

    garbage_bytes: int  # bytes skipped while looking for a valid record
    resyncs: int  # times the decoder lost and regained sync

    def feed(self, data: bytes) -> Sequence[R_co]:
        """Append ``data`` and return every complete record now available; never raises."""
        ...


class DecoderBase(ABC, Generic[R]):
    """A decoder built on one pure function ``decode_one(buffer, start)``.

    ``decode_one`` returns ``(record, end)`` for a record starting at ``start``, ``None`` when the
    buffer holds only the beginning of one, and raises ``ProtocolError`` when the bytes at
    ``start`` cannot begin a record. On an error the decoder drops one byte and rescans, so a
    record that starts inside garbage is still found (VRPN flushes its whole input instead).
    """

    max_pending: ClassVar[int] = 4096

    def __init__(self) -> None:
        self._buffer = bytearray()
        self.garbage_bytes = 0
        self.resyncs = 0
        self._in_garbage = False

    @abstractmethod
    def decode_one(self, buffer: bytes | bytearray, start: int) -> tuple[R, int] | None: ...

    def decode_run(self, buffer: bytes | bytearray, start: int) -> tuple[list[R], int] | None:
        """Optionally decode a run of clean records at ``start`` in one go (a family's fast path
        for bursts); None hands the bytes to ``decode_one``. Must give the records
        ``decode_one`` would."""
        return None

    def reset(self) -> None:
        """Forget any partial record (after the link was flushed or reopened)."""
        self._buffer.clear()
        self._in_garbage = False

    def feed(self, data: bytes) -> list[R]:
        self._buffer += data
        records: list[R] = []
        start = 0
        buffer = self._buffer
        while start < len(buffer):
            run = None if self._in_garbage else self.decode_run(buffer, start)
            if run is not None:
                records += run[0]
                start = run[1]
                continue
            try:
                result = self.decode_one(buffer, start)
            except ProtocolError:
                self.garbage_bytes += 1
                if not self._in_garbage:
                    self._in_garbage = True
                    self.resyncs += 1
                start += 1
                continue
            if result is None:
                break
            record, start = result
            self._in_garbage = False
            records.append(record)
        del buffer[:start]
        if len(buffer) > self.max_pending:
            self.garbage_bytes += len(buffer)
            buffer.clear()
        return records

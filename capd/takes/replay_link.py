"""The replay link: a take's raw bytes from one device, re-delivered at their recorded times; no
protocol knowledge (the real driver decodes them as if the unit were there).

URL: ``replay:///path/to/NAME.take?device=NAME[&speed=X][&loop=1]``. ``device`` may be left out
when the take holds raw bytes from one device only.

When the bytes start: the take holds only what the driver read, answers included, but not what
it wrote, so the link lines the recording up with the driver's own conversation. Drivers stop
the unit, drain and flush (``discard_input``), then ask their first question; the first recorded
bytes are that answer, so they are released by the first write after the first flush, and the
rest follow at their recorded spacing (``speed`` times faster). A driver that does not flush
within ``ANCHOR_GRACE_S`` of ``open`` gets the first bytes then, the rest likewise. Everything
already due is returned in one read; ``discard_input`` drops nothing. Writes are accepted and
dropped. After the last record the link stays open and silent, or starts over with ``loop=1``.
"""

from __future__ import annotations

import threading
from collections import deque
from urllib.parse import unquote, urlsplit

from capd.clock import Clock, MonotonicClock
from capd.drivers.links import query_params
from capd.drivers.wire import SerialSettings
from capd.errors import ConfigError, FormatError, LinkError, Problem
from capd.takes.model import RawRecord
from capd.takes.reader import TakeReader

_KEYS = {"device", "speed", "loop"}
ANCHOR_GRACE_S = 0.5


class ReplayLink:
    """Raw device bytes from a take, on the recorded schedule."""

    def __init__(
        self, path: str, device: str | None, speed: float = 1.0, loop: bool = False, clock: Clock | None = None
    ) -> None:
        self.path = path
        self.device = device
        self.speed = speed
        self.loop = loop
        self.clock: Clock = clock or MonotonicClock()
        self.description = f"replay of {device or 'raw bytes'} from {path}"
        self._records: list[RawRecord] | None = None
        self._pending: deque[RawRecord] = deque()
        self._origin_ns = 0
        self._first_ns = 0
        self._opened_ns = 0
        self._anchored = False
        self._flushed = False
        self._cancel = threading.Event()
        self.bytes_written = 0

    @classmethod
    def from_url(cls, url: str, defaults: SerialSettings | None = None) -> ReplayLink:
        parts = urlsplit(url)
        path = unquote(parts.netloc + parts.path)
        params = query_params(url)
        problems = [
            Problem(k, "unknown replay parameter (known: device, speed, loop)") for k in params if k not in _KEYS
        ]
        try:
            speed = float(params.get("speed", "1"))
        except ValueError:
            problems.append(Problem("speed", f"expected a number, got {params['speed']!r}"))
            speed = 1.0
        if speed <= 0:
            problems.append(Problem("speed", "must be more than 0"))
        if not path:
            problems.append(Problem("", "replay:// needs a take's path"))
        if problems:
            raise ConfigError(url, problems)
        return cls(path, params.get("device"), speed, params.get("loop", "0") in ("1", "true", "yes"))

    def _load(self) -> list[RawRecord]:
        try:
            with TakeReader(self.path) as reader:
                records = [r for r in reader.records() if isinstance(r, RawRecord)]
        except FormatError as error:
            raise LinkError(str(error)) from error
        devices = sorted({r.device for r in records})
        if self.device is None:
            if len(devices) != 1:
                raise LinkError(f"{self.path}: holds raw bytes of {devices or 'no device'}; name one with ?device=")
            self.device = devices[0]
        chosen = [r for r in records if r.device == self.device]
        if not chosen:
            raise LinkError(f"{self.path}: no raw bytes from device {self.device!r} (it has {devices})")
        return chosen

    def open(self) -> None:
        if self._records is None:
            self._records = self._load()
        self._restart()
        self._opened_ns = self.clock.now_ns()
        self._anchored = False
        self._flushed = False

    def _restart(self) -> None:
        assert self._records is not None
        self._pending = deque(self._records)
        self._anchor(self.clock.now_ns(), self._records[0].t_host_ns)

    def _anchor(self, origin_ns: int, first_ns: int) -> None:
        """From now on, a record recorded at ``first_ns`` is due at ``origin_ns``."""
        self._origin_ns = origin_ns
        self._first_ns = first_ns
        self._anchored = True

    @property
    def exhausted(self) -> bool:
        """Every recorded byte delivered, and no loop to start over."""
        return self._anchored and not self._pending and not self.loop

    def close(self) -> None:
        self._pending.clear()

    def _due_ns(self, record: RawRecord) -> int:
        return self._origin_ns + round((record.t_host_ns - self._first_ns) / self.speed)

    def read(self, timeout_s: float) -> bytes:
        if self._records is None:
            raise LinkError(f"{self.description} is not open")
        if not self._anchored:
            held_ns = self._opened_ns + round(ANCHOR_GRACE_S * 1e9) - self.clock.now_ns()
            if held_ns > 0:
                self._wait(min(timeout_s, held_ns / 1e9))
                return b""
            self._anchor(self.clock.now_ns(), self._records[0].t_host_ns)
        if not self._pending:
            if not self.loop:
                self._wait(timeout_s)
                return b""
            self._restart()
        wait_ns = self._due_ns(self._pending[0]) - self.clock.now_ns()
        if wait_ns > 0:
            if wait_ns > timeout_s * 1e9:
                self._wait(timeout_s)
                return b""
            if self._wait(wait_ns / 1e9):
                return b""
        now = self.clock.now_ns()
        chunks = []
        while self._pending and self._due_ns(self._pending[0]) <= now:
            chunks.append(self._pending.popleft().data)
        return b"".join(chunks)

    def _wait(self, seconds: float) -> bool:
        """Wait; True (and the cancel consumed, like pyserial's ``cancel_read``) when cancelled."""
        if self.clock.wait(seconds, self._cancel):
            self._cancel.clear()
            return True
        return False

    def write(self, data: bytes) -> None:
        self.bytes_written += len(data)
        if not self._anchored and self._flushed and self._pending:
            self._anchor(self.clock.now_ns(), self._pending[0].t_host_ns)

    def discard_input(self) -> None:
        """Drops nothing (the take holds only bytes the driver read); the first flush marks the
        start of the driver's conversation."""
        self._flushed = True

    def cancel(self) -> None:
        self._cancel.set()


def open_replay(url: str, defaults: SerialSettings) -> ReplayLink:
    return ReplayLink.from_url(url, defaults)

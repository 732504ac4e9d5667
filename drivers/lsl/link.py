"""The ``lsl://`` link: one LSL stream resolved and pulled with pylsl; the only module of the family
that imports it. No decoding: samples leave as the protocol's packets.

URL: ``lsl://type=MoCap&name=NAME`` (or ``&source_id=ID``, ``&hostname=HOST``); the keys may also
follow a ``?``. ``open`` resolves the stream (a short, bounded wait; when nothing answers the
runner retries with backoff), opens an inlet and queues the stream's header. ``read`` pulls what
arrived within the timeout, and stamps every sample with its age: this host's LSL clock now less
the sender's timestamp plus LSL's clock offset (``time_correction``), so no sample is released
before the first offset is known. A stream that goes away (the sender killed) raises
``LinkClosed``; the inlet does not recover on its own, the runner reopens the link instead.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from typing import Any
from urllib.parse import parse_qsl, urlsplit

import numpy as np

from capd.drivers.lsl import protocol as lp
from capd.drivers.wire import SerialSettings
from capd.errors import ConfigError, LinkClosed, LinkError, Problem

log = logging.getLogger("capd.device")

KEYS = ("type", "name", "source_id", "hostname")
RESOLVE_WAIT_S = 0.25  # one resolution round; the runner's backoff paces the retries
OPEN_TIMEOUT_S = 1.0
OFFSET_REFRESH_S = 1.0
MAX_CHUNK = 512
MAX_HELD_SAMPLES = 8192  # kept while the first clock offset is measured (about 0.6 s on loopback)


def loopback_api_config(session_id: str) -> str:
    """An ``lsl_api.cfg`` that keeps liblsl on this machine: resolution queries go to 127.0.0.1
    alone with a TTL of 0 (``ResolveScope = machine``), over IPv4 on the loopback interface, and
    to every outlet's own port on 127.0.0.1 (``KnownPeers``: the shared multicast port is bound
    by every outlet on the machine, and a unicast query reaches only one of them), in the session
    ``session_id`` (streams of other sessions stay invisible). For a studio on one machine, the
    tests and the benchmarks."""
    return (
        "[ports]\nIPv6 = disable\n\n"
        "[multicast]\nResolveScope = machine\nListenAddress = 127.0.0.1\nInterfaces = {127.0.0.1}\n\n"
        f"[lab]\nSessionID = {session_id}\nKnownPeers = {{127.0.0.1}}\n\n"
        "[log]\nlevel = -3\n"
    )


def _pylsl() -> Any:
    import pylsl  # noqa: PLC0415 - liblsl loads only when a rig reads or writes LSL

    return pylsl


def predicate(url: str) -> str:
    """The XPath predicate that ``url`` asks LSL for; ``ConfigError`` when it asks for nothing."""
    parts = urlsplit(url)
    pairs = parse_qsl(parts.netloc, keep_blank_values=True) + parse_qsl(parts.query, keep_blank_values=True)
    problems = [Problem(key, f"unknown lsl:// key (known: {', '.join(KEYS)})") for key, _ in pairs if key not in KEYS]
    problems += [Problem(key, "may not contain a quote") for key, value in pairs if "'" in value]
    wanted = {key: value for key, value in pairs if key in KEYS and value}
    if not ({"name", "source_id"} & wanted.keys()):
        problems.append(Problem("", f"{url!r} must name the stream (name=… or source_id=…)"))
    if problems:
        raise ConfigError(url, problems)
    wanted.setdefault("type", lp.STREAM_TYPE)
    return " and ".join(f"{key}='{value}'" for key, value in wanted.items())


class LslLink:
    """One LSL stream's samples as packets."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.predicate = predicate(url)
        self.description = f"LSL stream where {self.predicate}"
        self._inlet: Any = None
        self._pending: deque[bytes] = deque()
        self._held: deque[tuple[Any, Any]] = deque()
        self._held_samples = 0
        self.dropped_samples = 0  # held too long without a clock offset
        self._offset_s: float | None = None
        self._offset_due = 0.0
        self._cancel = threading.Event()
        self.offset_s: float | None = None  # the last clock offset, for the status

    def open(self) -> None:
        pylsl = _pylsl()
        self._cancel.clear()
        found = pylsl.resolve_bypred(self.predicate, 1, RESOLVE_WAIT_S)
        if not found:
            raise LinkError(f"no {self.description} answers on the network")
        if found[0].channel_format() == pylsl.cf_string:
            raise LinkError(f"{self.description} is a stream of strings, not of positions")
        inlet = pylsl.StreamInlet(found[0], max_chunklen=1, recover=False)
        try:
            inlet.open_stream(OPEN_TIMEOUT_S)
            info = inlet.info(OPEN_TIMEOUT_S)
        except (pylsl.util.TimeoutError, pylsl.util.LostError) as error:
            inlet.close_stream()
            raise LinkError(f"{self.description}: {error or 'no answer'}") from None
        self._inlet = inlet
        self._offset_s = None
        self._offset(pylsl.local_clock())  # starts measuring the offset now
        self.discard_input()
        self._pending.clear()
        self._pending.append(lp.encode_description(info.as_xml()))
        log.info("connected to LSL stream %s (%s) on %s", info.name(), info.source_id(), info.hostname())

    def close(self) -> None:
        inlet, self._inlet = self._inlet, None
        if inlet is not None:
            inlet.close_stream()

    def _offset(self, now_s: float) -> float | None:
        if self._offset_s is None or now_s >= self._offset_due:
            try:
                self._offset_s = float(self._inlet.time_correction(0.0))  # never waits
                self._offset_due = now_s + OFFSET_REFRESH_S
                self.offset_s = self._offset_s
            except _pylsl().util.TimeoutError:  # the first estimate is still being measured
                pass
        return self._offset_s

    def read(self, timeout_s: float) -> bytes:
        if self._pending:
            return self._pending.popleft()
        inlet = self._inlet
        if inlet is None or self._cancel.is_set():
            return b""
        pylsl = _pylsl()
        try:
            values, stamps = inlet.pull_chunk(timeout=timeout_s, max_samples=MAX_CHUNK, min_samples=1, as_numpy=True)
        except pylsl.util.LostError:
            raise LinkClosed(f"{self.description} went away") from None
        if len(stamps):
            self._hold(values, stamps)
        offset = self._offset(pylsl.local_clock())
        if offset is None or not self._held:
            return b""
        held = list(self._held)
        self._held.clear()
        self._held_samples = 0
        values = np.concatenate([v for v, _ in held]).astype(np.float32)
        stamps = np.concatenate([t for _, t in held])
        # The age is taken last, so the runner's arrival time (read right after this returns)
        # less the age is the acquisition time on this host's clock, to a few microseconds.
        ages = np.round((pylsl.local_clock() - (stamps + offset)) * 1e9).astype(np.int64)
        return lp.encode_samples(ages, values)

    def _hold(self, values: Any, stamps: Any) -> None:
        self._held.append((values, stamps))
        self._held_samples += len(stamps)
        while self._held_samples > MAX_HELD_SAMPLES:
            _, oldest = self._held.popleft()
            self._held_samples -= len(oldest)
            if not self.dropped_samples:
                log.warning("%s: no clock offset yet; dropping the oldest samples", self.description)
            self.dropped_samples += len(oldest)

    def write(self, data: bytes) -> None:
        """An inlet sends nothing; writes are dropped."""

    def discard_input(self) -> None:
        self._held.clear()
        self._held_samples = 0

    def cancel(self) -> None:
        self._cancel.set()


def open_lsl(url: str, defaults: SerialSettings | None = None) -> LslLink:
    return LslLink(url)

"""The lifecycle every device driver shares, as a transition table with a watchdog; no protocol.

A family supplies a ``Driver`` (how to configure the unit and how to turn bytes into samples);
``DeviceRunner`` owns the link and walks the states::

    connecting ──opened──▶ configuring ──configured──▶ streaming ──silent──▶ resyncing
        ▲                   │failed   ▲                  │  ▲                 │  │  │
        │                   │         │                  │  └────records──────┘  │  │
        │                   │         └──────silent, past patience_s─────────────┘  │
        │                   ▼                            │lost                      │lost
        └───elapsed──── backoff ◀────────────────────────┴──────────────────────────┘

Recovery costs no more than the fault: a stream that falls silent is resynced (input and partial
records dropped) and then waited for, link open, for the driver's ``patience_s``, so a dropout
or a baud glitch shorter than that ends with the first valid record, with nothing sent to the
unit. Only a unit silent for longer is configured again, on the same link; only a link that
fails is closed and reopened after a backoff; and a driver resets its unit (a FASTRAK's ^Y) only
after configuring it failed twice.

``step`` does a bounded amount of work (one read, one configure attempt, or a short wait) and
returns the samples decoded, so the pipeline's reader thread stops within a read timeout of
being asked. Time comes from the injected clock; tests drive a runner with a ``FakeClock``.
"""

from __future__ import annotations

import logging
import threading
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, ClassVar, Literal, TypeVar, cast

from capd.clock import Clock
from capd.drivers.links import Link, SelectableLink
from capd.drivers.probing import Probe
from capd.drivers.wire import Decoder, DecoderBase, SerialSettings
from capd.errors import DeviceError, LinkBusy, LinkError, ProtocolError
from capd.frame import ChannelKind, Reading

R = TypeVar("R")

log = logging.getLogger("capd.device")


class DeviceState(Enum):
    CONNECTING = "connecting"
    CONFIGURING = "configuring"
    STREAMING = "streaming"
    RESYNCING = "resyncing"
    BACKOFF = "backoff"


STREAMING_STATES = (DeviceState.STREAMING, DeviceState.RESYNCING)  # records flow, or are waited for

TRANSITIONS: dict[tuple[DeviceState, str], DeviceState] = {
    (DeviceState.CONNECTING, "opened"): DeviceState.CONFIGURING,
    (DeviceState.CONNECTING, "failed"): DeviceState.BACKOFF,
    (DeviceState.CONFIGURING, "configured"): DeviceState.STREAMING,
    (DeviceState.CONFIGURING, "failed"): DeviceState.BACKOFF,
    (DeviceState.CONFIGURING, "lost"): DeviceState.BACKOFF,
    (DeviceState.STREAMING, "silent"): DeviceState.RESYNCING,
    (DeviceState.STREAMING, "lost"): DeviceState.BACKOFF,
    (DeviceState.RESYNCING, "records"): DeviceState.STREAMING,
    (DeviceState.RESYNCING, "silent"): DeviceState.CONFIGURING,
    (DeviceState.RESYNCING, "lost"): DeviceState.BACKOFF,
    (DeviceState.BACKOFF, "elapsed"): DeviceState.CONNECTING,
}


@dataclass
class DeviceStatus:
    """Per-device state and counters, read by the status line and the control interfaces."""

    name: str
    family: str
    link: str
    state: DeviceState = DeviceState.CONNECTING
    records: int = 0
    samples: int = 0
    garbage_bytes: int = 0
    resyncs: int = 0
    duplicates: int = 0
    reopens: int = 0
    device_errors: int = 0  # records the device itself flagged with an error code
    last_error: str | None = None
    model: str | None = None  # as the unit reports it, where the protocol says
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "family": self.family,
            "link": self.link,
            "state": self.state.value,
            "records": self.records,
            "samples": self.samples,
            "garbage_bytes": self.garbage_bytes,
            "resyncs": self.resyncs,
            "duplicates": self.duplicates,
            "reopens": self.reopens,
            "device_errors": self.device_errors,
            "last_error": self.last_error,
            "model": self.model,
            **self.extra,
        }


class DeviceIO:
    """What a driver may do with its link while configuring: write, read with a deadline, wait."""

    def __init__(self, link: Link, clock: Clock, cancel: threading.Event) -> None:
        self.link = link
        self.clock = clock
        self.cancel = cancel

    def write(self, data: bytes) -> None:
        self.link.write(data)

    def read(self, timeout_s: float) -> bytes:
        return self.link.read(timeout_s)

    def wait(self, seconds: float) -> None:
        """Wait (a unit's reset time, a pause between commands); stop early when cancelled."""
        if self.clock.wait(seconds, self.cancel):
            raise DeviceError("stopped while configuring")

    def drain(self, seconds: float) -> bytes:
        """Read and return everything that arrives within ``seconds``."""
        deadline = self.clock.now_ns() + round(seconds * 1e9)
        chunks = []
        while not self.cancel.is_set():
            remaining = (deadline - self.clock.now_ns()) / 1e9
            if remaining <= 0:
                break
            chunk = self.link.read(min(remaining, 0.05))
            if chunk:
                chunks.append(chunk)
            else:
                self.clock.wait(0.0)  # a fake clock must still move when nothing arrives
        return b"".join(chunks)

    def expect(self, decoder: Decoder[R], accept: Callable[[R], bool], timeout_s: float) -> R | None:
        """Feed input to ``decoder`` until a record that ``accept`` takes arrives, or None."""
        deadline = self.clock.now_ns() + round(timeout_s * 1e9)
        while not self.cancel.is_set():
            remaining = (deadline - self.clock.now_ns()) / 1e9
            if remaining <= 0:
                return None
            chunk = self.link.read(min(remaining, 0.05))
            if not chunk:
                self.clock.wait(0.0)
                continue
            for record in decoder.feed(chunk):
                if accept(record):
                    return record
        return None


def feed_counted(decoder: DecoderBase[R], data: bytes, status: DeviceStatus) -> list[R]:
    """Feed ``data`` to ``decoder``; count its records, garbage and resyncs in ``status``."""
    garbage, resyncs = decoder.garbage_bytes, decoder.resyncs
    records = decoder.feed(data)
    status.garbage_bytes += decoder.garbage_bytes - garbage
    status.resyncs += decoder.resyncs - resyncs
    status.records += len(records)
    return records


class DuplicateCounter:
    """Counts records identical to the same channel's previous one: a unit polled faster than it
    samples repeats itself."""

    def __init__(self) -> None:
        self._last: dict[int, object] = {}

    def clear(self) -> None:
        self._last.clear()

    def check(self, channel: int, record: object, status: DeviceStatus) -> None:
        if self._last.get(channel) == record:
            status.duplicates += 1
        self._last[channel] = record


class PollPacer:
    """When a polled-mode driver sends its next request: every ``1/hz`` seconds, and after a
    stall from now on rather than in a burst of requests to catch up."""

    def __init__(self, hz: float) -> None:
        self.period_ns = round(1e9 / hz)
        self.next_ns = 0

    def restart(self, now_ns: int) -> None:
        self.next_ns = now_ns

    def due(self, now_ns: int) -> bool:
        if now_ns < self.next_ns:
            return False
        self.next_ns = max(self.next_ns + self.period_ns, now_ns)
        return True


class Driver(ABC):
    """The family-specific half of a device: configure it, decode its bytes into samples."""

    family: ClassVar[str]
    display_name: ClassVar[str] = ""  # for messages ("Flock of Birds"); the family name if empty
    channel_kind: ClassVar[ChannelKind] = ChannelKind.SENSOR

    def __init__(self, name: str, clock: Clock) -> None:
        self.name = name
        self.clock = clock

    @property
    @abstractmethod
    def channels(self) -> list[int]:
        """The device channel numbers this driver produces samples for (stations, birds...)."""

    @property
    def watchdog_s(self) -> float:
        """How long the stream may stay silent before the runner resyncs."""
        return 0.5

    @property
    def patience_s(self) -> float:
        """How long a resynced stream is waited for before the unit is configured again: longer
        than the dropouts a studio sees (a knocked cable, a glitch of a few seconds)."""
        return 4.0

    @abstractmethod
    def configure(self, io: DeviceIO, status: DeviceStatus) -> None:
        """Bring the unit from any state into streaming; raise ``DeviceError`` if it will not."""

    @abstractmethod
    def decode(self, data: bytes, t_host_ns: int, status: DeviceStatus) -> Sequence[Reading]:
        """Turn bytes (or one packet) read at ``t_host_ns`` into readings, counting what the
        status shows."""

    def resync(self, io: DeviceIO) -> None:
        """Called when the stream went silent: by default drop input and partial records."""
        io.link.discard_input()
        decoder = getattr(self, "decoder", None)  # the family's decoder, when it keeps one there
        if isinstance(decoder, DecoderBase):
            decoder.reset()

    def poll(self, io: DeviceIO, now_ns: int) -> None:  # noqa: B027 - optional hook
        """Called before each read while streaming; polled-mode drivers send their request here."""

    @property
    def polled(self) -> bool:
        """Whether ``poll`` asks the unit for its records (polled mode): such a device keeps a
        reader of its own, whose turns pace the requests."""
        return False

    def silence_message(self, link: Link, seconds: float, garbage: bool) -> str:
        """What to tell the user when no valid record arrived for ``seconds``."""
        unit = self.display_name or self.family
        if garbage:
            return f"no valid {unit} record on {link.description} in {seconds:g} s; is the unit set to another rate?"
        return (
            f"no answer from {unit} on {link.description} in {seconds:g} s; "
            "is it connected and powered, and set to this rate?"
        )


@dataclass(frozen=True)
class Backoff:
    """Reopen delays: ``initial_s`` doubling up to ``max_s``."""

    initial_s: float = 0.25
    max_s: float = 5.0

    def delay(self, attempt: int) -> float:
        return float(min(self.initial_s * (2 ** max(attempt - 1, 0)), self.max_s))


class DeviceRunner:
    """Runs one driver over one link through the lifecycle table; one thread calls ``step``."""

    read_timeout_s: ClassVar[float] = 0.05

    def __init__(
        self,
        driver: Driver,
        link: Link,
        clock: Clock,
        backoff: Backoff | None = None,
    ) -> None:
        self.driver = driver
        self.link = link
        self.clock = clock
        self.backoff = backoff or Backoff()
        self.status = DeviceStatus(driver.name, driver.family, link.description)
        self.cancel = threading.Event()
        self._failures = 0
        self._backoff_until_ns = 0
        self._last_record_ns = 0
        self._silence_start_ns = 0
        self._garbage_at_silence = 0

    @property
    def state(self) -> DeviceState:
        return self.status.state

    def _fire(self, event: str, error: str | None = None) -> None:
        new = TRANSITIONS[(self.status.state, event)]
        if error is not None and error != self.status.last_error:
            log.warning("%s: %s", self.driver.name, error)
        if error is not None:
            self.status.last_error = error
        if new is not self.status.state:
            log.info("%s: %s -> %s", self.driver.name, self.status.state.value, new.value)
        self.status.state = new
        if new is DeviceState.BACKOFF:
            self.link.close()
            self._failures += 1
            self._backoff_until_ns = self.clock.now_ns() + round(self.backoff.delay(self._failures) * 1e9)

    def step(self) -> Sequence[Reading]:
        """Do one bounded piece of work and return the samples it decoded."""
        state = self.status.state
        if self.cancel.is_set():
            return []
        try:
            if state is DeviceState.CONNECTING:
                self._connect()
            elif state is DeviceState.CONFIGURING:
                self._configure()
            elif state is DeviceState.BACKOFF:
                remaining = (self._backoff_until_ns - self.clock.now_ns()) / 1e9
                if remaining > 0:
                    self.clock.wait(min(remaining, 0.1), self.cancel)
                if self.clock.now_ns() >= self._backoff_until_ns:
                    self.status.reopens += 1
                    self._fire("elapsed")
            else:
                return self._stream()
        except LinkError as exc:
            self._fire("lost" if state is not DeviceState.CONNECTING else "failed", str(exc))
        return []

    def _connect(self) -> None:
        self.link.open()
        self._fire("opened")

    def open_first(self) -> None:
        """The first open, before the rig runs: a port another program holds raises ``LinkBusy``
        (a daemon that would only ever retry should refuse to start); any other failure is the
        lifecycle's, retried after a backoff like a unit not plugged in yet."""
        if self.status.state is not DeviceState.CONNECTING:
            return
        try:
            self._connect()
        except LinkBusy:
            raise
        except LinkError as exc:
            self._fire("failed", str(exc))

    def _configure(self) -> None:
        io = DeviceIO(self.link, self.clock, self.cancel)
        try:
            self.driver.configure(io, self.status)
        except (DeviceError, ProtocolError) as exc:
            if not self.cancel.is_set():
                self._fire("failed", str(exc))
            return
        now = self.clock.now_ns()
        self._last_record_ns = now
        self._silence_start_ns = now
        self._garbage_at_silence = self.status.garbage_bytes
        self._failures = 0
        self._fire("configured")

    def descriptor(self) -> int | None:
        """While streaming, the descriptor a selector shared with other devices can wait on for
        this one's bytes (then ``turn`` reads them); None when only ``step`` can serve it: a link
        that cannot be selected, or a polled driver, whose requests ``step``'s turns pace."""
        if self.driver.polled or not isinstance(self.link, SelectableLink):
            return None
        return self.link.descriptor()

    def turn(self, readable: bool) -> Sequence[Reading]:
        """A streaming step without a wait, for a reader that serves many devices with one
        selector: read what it found (``readable``), or else only look at how long the stream has
        been silent; the samples decoded, as from ``step``. Does nothing outside streaming."""
        if self.cancel.is_set() or self.status.state not in STREAMING_STATES:
            return []
        try:
            data = cast(SelectableLink, self.link).read_ready() if readable else b""
            return self._decoded(data, self.clock.now_ns())
        except LinkError as exc:
            self._fire("lost", str(exc))
        return []

    def _stream(self) -> Sequence[Reading]:
        io = DeviceIO(self.link, self.clock, self.cancel)
        self.driver.poll(io, self.clock.now_ns())
        data = self.link.read(self.read_timeout_s)
        now = self.clock.now_ns()
        if not data:
            self.clock.wait(0.0)  # a fake clock must still move when nothing arrives
        return self._decoded(data, now)

    def _decoded(self, data: bytes, now: int) -> Sequence[Reading]:
        """The samples in ``data`` read at ``now``; the watchdog's transitions when there are none."""
        samples: Sequence[Reading] = ()
        if data:
            samples = self.driver.decode(data, now, self.status)
        if samples:
            self.status.samples += len(samples)
            self._last_record_ns = now
            if self.status.state is DeviceState.RESYNCING:
                self._fire("records")
            self._silence_start_ns = now
            self._garbage_at_silence = self.status.garbage_bytes
            return samples
        silent_s = (now - self._last_record_ns) / 1e9
        if silent_s < self.driver.watchdog_s:
            return samples
        garbage = self.status.garbage_bytes > self._garbage_at_silence
        if self.status.state is DeviceState.STREAMING:
            self.driver.resync(DeviceIO(self.link, self.clock, self.cancel))
            self._fire("silent")
            self._last_record_ns = now  # the resync gets its own watchdog period
        else:
            waited = (now - self._silence_start_ns) / 1e9
            if waited < self.driver.watchdog_s + self.driver.patience_s:
                return samples
            self._fire("silent", self.driver.silence_message(self.link, round(waited, 1), garbage))
        return samples

    def stop(self) -> None:
        """Ask ``step`` to return at once and close the link (from any thread)."""
        self.cancel.set()
        self.link.cancel()

    def close(self) -> None:
        self.link.close()


@dataclass(frozen=True, slots=True)
class UsbId:
    """One USB or HID identity a family's units enumerate with."""

    vendor: int
    product: int
    model: str
    vendor_name: str
    bus: Literal["usb", "hid"] = "usb"
    needs_firmware: bool = False  # enumerates so until the vendor's firmware is downloaded to it


def _stated_by_the_unit(options: Any) -> float | None:
    return None


@dataclass(frozen=True)
class LineLoad:
    """What one whole frame puts on a serial unit's line with given options: ``records`` records
    of ``record_bytes`` wire bytes each (the output format the driver configures), one per
    channel listed under the options key ``channels_key`` (``stations``, ``sensors``, ``birds``);
    ``shorter`` is the option that would shorten the record (``record_format = "binary"``), or
    empty when none would."""

    records: int
    record_bytes: int
    channels_key: str
    shorter: str = ""

    @property
    def frame_bytes(self) -> int:
        return self.records * self.record_bytes


def bits_per_byte(settings: SerialSettings) -> int:
    """Start bit, data bits, parity bit if any, stop bits: 10 for 8N1."""
    return 1 + settings.bytesize + (settings.parity != "N") + settings.stopbits


@dataclass(frozen=True)
class Family:
    """Everything capd knows about a device family, in one record: how the config names and checks
    it, how its driver is built, its line settings, its simulator, how ``capd devices`` finds it
    (USB/HID identities, a probe question), and the set-ups the conformance suite runs it in."""

    name: str
    options: type[Any]  # a frozen dataclass, checked by capd.options.parse_options
    serial_defaults: SerialSettings | None  # None: not a serial unit (USB, HID)
    build: Callable[[str, Any, Clock], Driver]
    description: str = ""
    simulator: str | None = None  # module with start(params, clock) for sim:// links
    usb_ids: tuple[UsbId, ...] = ()
    probe: Probe | None = None
    probe_rank: int = 50  # probes run lowest first (a question harmless to the units asked later)
    # (simulator parameters, driver options) the conformance suite runs the family with
    test_setups: tuple[tuple[Mapping[str, str], Mapping[str, Any]], ...] = (({}, {}),)
    # The unit's own rate of whole frames (every channel once) with these options, in Hz, as its
    # manual states it; None when only the unit says, once connected (an LSL stream's rate).
    nominal_rate_hz: Callable[[Any], float | None] = _stated_by_the_unit
    # What a frame puts on the serial line with these options; None: not a serial unit (USB, HID, LSL).
    line_load: Callable[[Any], LineLoad] | None = None

    def rate_hz(self, options: Any) -> float | None:
        """The rate frames arrive at with these options: the unit's own, or in polled mode the
        polls', never more than the unit measures (faster polls only repeat records)."""
        unit = self.nominal_rate_hz(options)
        if unit is not None and getattr(options, "mode", None) == "polled":
            return min(float(options.poll_hz), unit)
        return unit

    def line_rate_hz(self, options: Any, settings: SerialSettings) -> float | None:
        """The most whole frames a second a serial line at ``settings`` carries with these
        options; None for a unit that is not on one."""
        if self.line_load is None:
            return None
        return settings.baud / bits_per_byte(settings) / self.line_load(options).frame_bytes

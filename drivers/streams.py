"""One reader for every streaming serial device: a selector over their ports; starts no thread.

A device's own reader thread connects and configures it and waits out its backoffs (work that
blocks for seconds); once the device streams over a link a selector can wait on, the thread
hands it here (``take``) and sleeps until it is handed back, which happens when the device
leaves streaming (its link failed, or it stayed silent past its patience and must be configured
again) or the reader stops. One thread then wakes for whichever unit's bytes arrived, reads them
once and decodes them: no GIL hand-off between eight readers woken a few microseconds apart,
and one wake serves every port found ready together. A unit that stalls or sends garbage holds
up no other: a turn is one non-blocking read of what arrived and its decoding (the decoder
resyncs and counts per device), and every device's silence is looked at on every pass that
has not served it for a read timeout.

The pipeline runs ``run`` on a thread of its own (``capd/pipeline.py`` starts every thread).
"""

from __future__ import annotations

import os
import selectors
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from capd.clock import Clock
from capd.drivers.lifecycle import STREAMING_STATES, DeviceRunner
from capd.frame import Reading


@dataclass(eq=False)
class _Stream:
    """A device while this reader serves it."""

    name: str
    runner: DeviceRunner
    descriptor: int
    handed_back: threading.Event
    turned_ns: int = 0  # when it was last read or looked at


class StreamReader:
    """Reads every device handed to it with one selector; ``deliver(name, readings)`` gets each
    turn's samples on the reader's thread, and ``beats[name]`` the time of each device's last turn
    (as its own reader thread marks its loop's)."""

    def __init__(self, clock: Clock, deliver: Callable[[str, Sequence[Reading]], None], beats: dict[str, int]) -> None:
        self.clock = clock
        self._deliver = deliver
        self._beats = beats
        self._selector = selectors.DefaultSelector()
        self._wake_read, self._wake_write = os.pipe()
        os.set_blocking(self._wake_read, False)
        os.set_blocking(self._wake_write, False)
        self._selector.register(self._wake_read, selectors.EVENT_READ, None)
        self._arriving: list[_Stream] = []
        self._arriving_lock = threading.Lock()
        self._streams: dict[int, _Stream] = {}
        self._stopped = False
        self.read_timeout_s = DeviceRunner.read_timeout_s

    def take(self, name: str, runner: DeviceRunner, handed_back: threading.Event) -> bool:
        """Serve ``runner`` (streaming) from now on, from the reader's thread, until it leaves
        streaming (``handed_back`` is set then, and when the reader stops); False when it cannot
        be served here (its link offers no descriptor) or the reader has stopped."""
        descriptor = runner.descriptor()
        if descriptor is None or runner.state not in STREAMING_STATES:
            return False
        with self._arriving_lock:
            if self._stopped:
                return False
            self._arriving.append(_Stream(name, runner, descriptor, handed_back))
        self.wake()
        return True

    def wake(self) -> None:
        """Make the reader's wait return now (a device handed over, or the reader asked to stop)."""
        with self._arriving_lock:
            if self._wake_write < 0:
                return
            try:
                os.write(self._wake_write, b"!")
            except BlockingIOError:  # the pipe is full: a wake is already pending
                return

    def run(self, stop: threading.Event) -> None:
        """Serve the devices handed over until ``stop`` is set (call ``wake`` after setting it);
        every device is handed back as it returns."""
        try:
            while not stop.is_set():
                # With no device to watch, nothing is due until one is handed over (a wake).
                self.serve_once(self.read_timeout_s if self._streams or self._arriving else None)
        finally:
            with self._arriving_lock:
                self._stopped = True
                arriving, self._arriving = self._arriving, []
            for stream in [*self._streams.values(), *arriving]:
                self._release(stream)

    def serve_once(self, timeout_s: float | None) -> None:
        """Take in the devices handed over, wait up to ``timeout_s`` for any device's bytes (None:
        for ever), read and decode what arrived, and look at the silence of every device no read
        has come to for a read timeout."""
        self._admit()
        ready = self._selector.select(timeout_s)
        now = self.clock.now_ns()
        for key, _ in ready:
            stream = key.data
            if stream is None:
                self._drain_wake()
            else:
                self._turn(stream, True, now)
        due = now - round(self.read_timeout_s * 1e9)
        for stream in [s for s in self._streams.values() if s.turned_ns <= due]:
            self._turn(stream, False, now)

    def close(self) -> None:
        """Free the selector and the wake pipe, once ``run`` has returned (or never ran)."""
        with self._arriving_lock:
            self._stopped = True
            if self._wake_write < 0:
                return
            self._selector.close()
            os.close(self._wake_read)
            os.close(self._wake_write)
            self._wake_read = self._wake_write = -1

    def _admit(self) -> None:
        if not self._arriving:
            return
        with self._arriving_lock:
            arriving, self._arriving = self._arriving, []
        for stream in arriving:
            stream.turned_ns = self.clock.now_ns()
            try:
                self._selector.register(stream.descriptor, selectors.EVENT_READ, stream)
            except (OSError, ValueError):  # a descriptor the selector cannot wait on: read it the old way
                stream.handed_back.set()
                continue
            self._streams[stream.descriptor] = stream

    def _drain_wake(self) -> None:
        try:
            os.read(self._wake_read, 4096)
        except BlockingIOError:
            return

    def _turn(self, stream: _Stream, readable: bool, now: int) -> None:
        runner = stream.runner
        readings = runner.turn(readable)
        stream.turned_ns = self._beats[stream.name] = now
        if runner.status.state not in STREAMING_STATES or runner.cancel.is_set():
            self._release(stream)  # back to its own thread: configuring, or a backoff
        if readings:
            self._deliver(stream.name, readings)

    def _release(self, stream: _Stream) -> None:
        if self._streams.get(stream.descriptor) is stream:
            del self._streams[stream.descriptor]
            # The link may be closed already (a failed link is closed as it fails); the selector
            # forgets the descriptor either way.
            self._selector.unregister(stream.descriptor)
        stream.handed_back.set()

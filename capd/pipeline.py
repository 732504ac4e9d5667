"""The pipeline: runs a built rig (``capd.rig.build_rig``); starts its threads (``capd.warm_up`` is the one other).

Threads, all joined on ``stop``: one per simulated device (its serving loop), one reader per
device (``DeviceRunner.step`` in a loop), one per output with a ``worker`` (the take writer),
one per service with a ``worker`` (control ports, discovery: given to ``start`` by the command
that wires them), and one for a frame source (a replayed take) when there is one.
``attach_output`` and ``detach_output`` add and remove an output while running (a take started
remotely); ``attach_source`` plays a frame source in place of the live devices (a replay started
remotely). A frame is processed on the thread of the reader that completed it: assembly, ring
(the frame as measured), stages, outputs, with no queue between the last byte read and the
datagram sent, which is what keeps the added latency down.
"""

from __future__ import annotations

import gc
import logging
import sys
import threading
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import numpy as np

from capd.assembly import Assembler, BurstDriver
from capd.clock import Clock
from capd.config import Config
from capd.drivers.lifecycle import STREAMING_STATES, DeviceState
from capd.drivers.streams import StreamReader
from capd.errors import OutputError
from capd.frame import Frame, Reading, RigLayout
from capd.outputs import Output
from capd.realtime import RealTime
from capd.rig import FrameSource, Rig, RunningDevice, describe_rig_to
from capd.rig_context import RigContext
from capd.ring import Ring
from capd.stages import Stage

log = logging.getLogger("capd.pipeline")
JOIN_TIMEOUT_S = 5.0
SWITCH_INTERVAL_S = 0.0002


class Service(Protocol):
    """A long-lived part of a running daemon that is not a frame sink (built by the command)."""

    name: str

    def open(self) -> None: ...

    def worker(self) -> Callable[[threading.Event], None] | None: ...

    def status(self) -> dict[str, Any]: ...

    def close(self) -> None: ...


class LatencyWindow:
    """The last few thousand per-frame latencies (last byte in → outputs done), in ns.

    The frame path only appends; the status thread works out the figures. That work holds the
    GIL every reader waits for, so it is one copy and one partial sort: ``list`` copies a deque
    in one C pass (numpy iterating it takes several times longer), and one ``np.partition`` at
    the ranks the median and the 99th percentile interpolate between (numpy's "linear" method:
    the figures ``np.median`` and ``np.percentile`` give) replaces the two sorts they would do."""

    def __init__(self, size: int = 4096) -> None:
        self._values: deque[int] = deque(maxlen=size)

    def add(self, value_ns: int) -> None:
        self._values.append(value_ns)

    def summary_ms(self) -> dict[str, float]:
        if not self._values:
            return {}
        values = np.array(list(self._values), dtype=np.int64)
        last = len(values) - 1
        positions = (0.5 * last, 0.99 * last)
        ranks = sorted({rank for p in positions for rank in (int(p), min(int(p) + 1, last))})
        ordered = np.partition(values, ranks)

        def at(position: float) -> float:
            low = int(position)
            high = min(low + 1, last)
            return float(ordered[low] + (ordered[high] - ordered[low]) * (position - low)) / 1e6

        return {"median": at(positions[0]), "p99": at(positions[1]), "max": float(values.max()) / 1e6}


class Pipeline:
    """Runs one rig: devices (or a frame source) → assembly → ring → stages → outputs."""

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        self.context: RigContext = rig.context
        self.config: Config = rig.config
        self.clock: Clock = rig.context.clock
        self.layout: RigLayout = rig.context.layout
        self.ring: Ring = rig.context.ring
        self.devices: list[RunningDevice] = rig.devices
        self.assembler: Assembler = rig.assembler
        self.stages: list[Stage] = rig.stages
        self.outputs: list[Output] = list(rig.outputs)
        self.source: FrameSource | None = rig.source
        self.services: list[Service] = []
        self.stop_event = threading.Event()
        self._threads: list[threading.Thread] = []
        self._attached: dict[int, tuple[threading.Event, threading.Thread | None]] = {}
        self.live_muted = False  # a replay is playing: the devices keep reading, their frames go nowhere
        self._lock = threading.Lock()
        self.frames_in = 0
        self.frames_out = 0
        self.output_errors = 0
        self.latency = LatencyWindow()
        self._rate_marks: deque[tuple[int, int]] = deque(maxlen=64)
        self.last_frame_ns = 0  # when the last frame left the outputs (at start: the start)
        self._beats: dict[str, int] = {}  # per device, when its reader last came round to it
        self._streams: StreamReader | None = None  # reads every streaming serial device (start)
        # The frame path's threads (readers, which also send to the outputs; a frame source) ask
        # for real-time priority when the rig says so; a refusal is logged once.
        self.realtime = RealTime(rig.config.rig.realtime)
        if getattr(self.assembler, "takes_blocks", False):
            for running in self.devices:
                if isinstance(running.runner.driver, BurstDriver):
                    running.runner.driver.bursts = True

    # ------------------------------------------------------------------------- the frame path

    def process(self, frame: Frame) -> None:
        """Ring, stages, outputs for one assembled frame (callers hold ``_lock``)."""
        self.frames_in += 1
        self.ring.push(frame)  # as measured: the stages read their history from the ring
        for stage in self.stages:
            frame = stage.process(frame)
        for output in self.outputs:
            try:
                output.send(frame)
            except Exception:  # one broken sink must not take the others down with it
                self.output_errors += 1
                log.exception("output %s failed on frame %d", output.name, frame.seq)
        self.frames_out += 1
        now = self.clock.now_ns()
        self.last_frame_ns = now
        if frame.t_last_byte_ns is not None:
            self.latency.add(now - frame.t_last_byte_ns)
        if self.frames_out % 16 == 0:
            self._rate_marks.append((now, self.frames_out))

    def _emit(self, frame: Frame) -> None:
        with self._lock:
            self.process(frame)

    def _deliver(self, device: str, readings: Sequence[Reading]) -> None:
        if readings and not self.live_muted:
            with self._lock:
                for frame in self.assembler.add(device, readings):
                    self.process(frame)

    def _read_device(self, running: RunningDevice, streams: StreamReader) -> None:
        """A device's own thread: connect, configure, back off; while the device streams over a
        port a selector can wait on, ``streams`` reads it and this thread sleeps until it is
        handed back (the device left streaming, or the pipeline stops)."""
        runner = running.runner
        name = running.config.name
        beats = self._beats
        handed_back = threading.Event()
        offered = False  # this spell of streaming was offered to ``streams`` (taken or not)
        self.realtime.promote_current_thread()
        while not self.stop_event.is_set():
            beats[name] = self.clock.now_ns()
            if runner.state not in STREAMING_STATES:
                offered = False
            elif not offered:
                offered = True
                if streams.take(name, runner, handed_back):
                    handed_back.wait()  # the device left streaming (or was not taken in after all)
                    handed_back.clear()
                    continue
            self._deliver(name, runner.step())
        runner.close()

    def _serve_streams(self, streams: StreamReader) -> None:
        self.realtime.promote_current_thread()
        streams.run(self.stop_event)

    # ---------------------------------------------------------------------------- lifecycle

    def _spawn(self, name: str, target: Callable[[], None]) -> threading.Thread:
        thread = threading.Thread(target=target, name=f"capd-{name}", daemon=True)
        self._threads.append(thread)
        thread.start()
        return thread

    def start(self, services: Sequence[Service] = ()) -> None:
        """Open outputs, then start every thread (``services``' too, already open); raises
        ``OutputError`` if an output fails."""
        # A reader woken by its device's bytes waits for the GIL up to the switch interval when
        # another thread runs Python code; CPython's default 5 ms would be the p99 latency.
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL_S))
        # Everything built so far lives as long as the rig: keep the collector from walking it
        # again and again, which would pause the frame path for milliseconds at a time.
        gc.collect()
        gc.freeze()
        self.services = list(services)
        opened: list[Output] = []
        try:
            for output in self.outputs:
                output.open()
                opened.append(output)
        except OutputError:
            for output in opened:
                output.close()
            for service in self.services:
                service.close()
            self.rig.close_devices()
            raise
        stop = self.stop_event
        self.last_frame_ns = self.clock.now_ns()
        self.realtime.promote_process()  # the threads started below inherit the base priority
        for output in self.outputs:
            work = output.worker()
            if work is not None:
                self._spawn(f"output-{output.name}", lambda work=work: work(stop))  # type: ignore[misc]
        for service in self.services:
            work = service.worker()
            if work is not None:
                self._spawn(f"service-{service.name}", lambda work=work: work(stop))  # type: ignore[misc]
        if self.devices:
            streams = self._streams = StreamReader(self.clock, self._deliver, self._beats)
            self._spawn("read-streams", lambda: self._serve_streams(streams))
        for running in self.devices:
            simulated = running.simulated
            if simulated is not None and simulated.serve is not None:
                serve = simulated.serve
                self._spawn(f"sim-{running.config.name}", lambda serve=serve: serve(stop))  # type: ignore[misc]
            self._spawn(f"read-{running.config.name}", lambda r=running: self._read_device(r, streams))  # type: ignore[misc]
        if self.source is not None:
            source = self.source
            self._spawn("source", lambda: self._play(source, stop))

    def _play(self, source: FrameSource, stop: threading.Event) -> None:
        self.realtime.promote_current_thread()
        source.run(stop, self._emit)

    def attach_output(self, output: Output) -> None:
        """Open ``output`` and feed it every frame from now on (the pipeline is running)."""
        describe_rig_to(self.rig, output)
        output.open()
        work = output.worker()
        stop = threading.Event()
        thread = self._spawn(f"output-{output.name}", lambda: work(stop)) if work is not None else None
        self._attached[id(output)] = (stop, thread)
        with self._lock:
            self.outputs = [*self.outputs, output]

    def detach_output(self, output: Output) -> None:
        """Stop feeding an attached output, stop its worker and close it."""
        with self._lock:
            self.outputs = [o for o in self.outputs if o is not output]
        stop, thread = self._attached.pop(id(output))
        stop.set()
        if thread is not None:
            thread.join(JOIN_TIMEOUT_S)
            self._threads.remove(thread)
        output.close()

    def attach_source(self, source: FrameSource) -> None:
        """Play ``source`` through the stages and outputs in place of the devices until it ends or
        ``detach_source``; its frames must have the rig's layout."""
        stop = threading.Event()

        def play() -> None:
            try:
                source.run(stop, self._emit)
            finally:
                self.live_muted = False

        self.live_muted = True
        self._attached[id(source)] = (stop, self._spawn("replay", play))

    def detach_source(self, source: FrameSource) -> None:
        """Stop an attached source (the live devices' frames flow again)."""
        stop, thread = self._attached.pop(id(source))
        stop.set()
        if thread is not None:
            thread.join(JOIN_TIMEOUT_S)
            self._threads.remove(thread)

    def stop(self) -> None:
        """Stop every thread, close links, outputs, the services given to ``start`` and simulators;
        safe to call twice."""
        self.stop_event.set()
        for attached_stop, _ in self._attached.values():
            attached_stop.set()
        self._attached.clear()
        for running in self.devices:
            running.runner.stop()
        if self._streams is not None:
            self._streams.wake()
        for thread in self._threads:
            thread.join(JOIN_TIMEOUT_S)
            if thread.is_alive():
                log.error("thread %s did not stop within %.0f s", thread.name, JOIN_TIMEOUT_S)
        self._threads.clear()
        if self._streams is not None:
            self._streams.close()
        for output in self.outputs:
            output.close()
        for service in self.services:
            service.close()
        self.rig.close_devices()

    def __enter__(self) -> Pipeline:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------------------ status

    def rate_hz(self) -> float:
        if len(self._rate_marks) < 2:
            return 0.0
        (t0, n0), (t1, n1) = self._rate_marks[0], self._rate_marks[-1]
        return (n1 - n0) / ((t1 - t0) / 1e9) if t1 > t0 else 0.0

    def status(self) -> dict[str, Any]:
        return {
            "rig": self.config.rig.name,
            "frames_in": self.frames_in,
            "frames_out": self.frames_out,
            "rate_hz": self.rate_hz(),
            "latency_ms": self.latency.summary_ms(),
            "output_errors": self.output_errors,
            "ring_overwritten": self.ring.overwritten,
            # Samples for channels the rig does not list (a station the config left out).
            "unknown_channels": getattr(self.assembler, "unknown_channels", 0),
            "devices": [d.runner.status.as_dict() for d in self.devices],
            "outputs": [o.status() for o in self.outputs],
            "services": [s.status() for s in self.services],
            # Rig kinds with counters of their own (the optical rig's per-camera counts).
            "assembler": self.assembler.status() if hasattr(self.assembler, "status") else {},
        }

    def frames_flowing(self, limit_s: float) -> bool:
        """Whether the frame path is alive: every device reader came round its loop within
        ``limit_s``, and a frame left the outputs within it unless the rig is legitimately idle
        (no device streaming: unplugged, reconnecting; a replay paused). systemd's watchdog is fed
        only while this holds, so a wedged reader, a stage that hangs or a deadlock restarts it."""
        now = self.clock.now_ns()
        limit_ns = round(limit_s * 1e9)
        readers_alive = all(now - self._beats.get(d.config.name, now) <= limit_ns for d in self.devices)
        streaming = any(d.runner.status.state is DeviceState.STREAMING for d in self.devices) and not self.live_muted
        if not streaming:
            return readers_alive
        return readers_alive and now - self.last_frame_ns <= limit_ns

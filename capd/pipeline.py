"""The pipeline: builds a rig from a config and runs it; the only module that starts threads.

Threads, all joined on ``stop``: one per simulated device (its serving loop), one reader per
device (``DeviceRunner.step`` in a loop), one per output with a ``worker`` (the take writer),
one per service with a ``worker`` (control ports, discovery: ``capd.control.services``),
and one for a frame source (a replayed take) when there is one. ``attach_output`` and
``detach_output`` add and remove an output while running (a take started remotely);
``attach_source`` plays a frame source in place of the live devices (a replay started remotely).
A frame is processed on the thread of the reader that completed it: assembly, stages, ring,
outputs, with no queue between the last byte read and the datagram sent, which is what keeps
the added latency down.
"""

from __future__ import annotations

import gc
import logging
import sys
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol
from urllib.parse import urlsplit

import numpy as np

from capd.assembly import Assembler, FillsGaps, SensorAssembler, SharesPrediction, assembler_spec
from capd.clock import Clock
from capd.config import Config, DeviceConfig
from capd.control import Service
from capd.control.services import build_services
from capd.drivers.lifecycle import DeviceRunner
from capd.drivers.links import Link, open_link, query_params
from capd.drivers.links.tee import TeeLink
from capd.errors import ConfigError, OutputError, Problem
from capd.frame import Channel, Frame, RigLayout
from capd.outputs import Output
from capd.ring import Ring
from capd.simulators import SimulatedDevice, starter
from capd.stages import Stage

log = logging.getLogger("capd.pipeline")
JOIN_TIMEOUT_S = 5.0
SWITCH_INTERVAL_S = 0.0002


class FrameSource(Protocol):
    """Frames that come ready-made (a replayed take) instead of from devices."""

    layout: RigLayout

    def run(self, stop: threading.Event, emit: Callable[[Frame], None]) -> None: ...


@dataclass
class RunningDevice:
    config: DeviceConfig
    runner: DeviceRunner
    simulated: SimulatedDevice | None


class LatencyWindow:
    """The last few thousand per-frame latencies (last byte in → outputs done), in ns."""

    def __init__(self, size: int = 4096) -> None:
        self._values: deque[int] = deque(maxlen=size)

    def add(self, value_ns: int) -> None:
        self._values.append(value_ns)

    def summary_ms(self) -> dict[str, float]:
        if not self._values:
            return {}
        values = np.fromiter(self._values, dtype=np.float64) / 1e6
        return {"median": float(np.median(values)), "p99": float(np.percentile(values, 99)), "max": float(values.max())}


def _link_for(device: DeviceConfig, clock: Clock) -> tuple[Link, SimulatedDevice | None]:
    where = f"device {device.name!r} link"
    if device.link.startswith("sim://"):
        parts = urlsplit(device.link)
        start = starter(parts.netloc)
        if start is None:
            raise ConfigError(where, [Problem("", f"no simulator for {parts.netloc!r}")])
        try:
            simulated = start(query_params(device.link), clock)
        except ValueError as exc:
            raise ConfigError(where, [Problem("", f"{device.link}: {exc}")]) from None
        return simulated.link, simulated
    return open_link(device.link, device.family.serial_defaults, where), None


class Pipeline:
    """One rig: devices (or a frame source) → assembly → stages → ring → outputs."""

    def __init__(self, config: Config, clock: Clock, source: FrameSource | None = None) -> None:
        self.config = config
        self.clock = clock
        self.source = source
        self.stop_event = threading.Event()
        self._threads: list[threading.Thread] = []
        self._attached: dict[int, tuple[threading.Event, threading.Thread | None]] = {}
        self.live_muted = False  # a replay is playing: the devices keep reading, their frames go nowhere
        self._lock = threading.Lock()
        self.devices: list[RunningDevice] = []
        self.frames_in = 0
        self.frames_out = 0
        self.output_errors = 0
        self.latency = LatencyWindow()
        self._rate_marks: deque[tuple[int, int]] = deque(maxlen=64)
        self.started_ns = clock.now_ns()
        try:
            self._build()
        except BaseException:
            self._close_devices()
            raise

    def _build(self) -> None:
        config = self.config
        channels: list[Channel] = []
        if self.source is None:
            for device in config.devices:
                link, simulated = _link_for(device, self.clock)
                driver = device.family.build(device.name, device.options, self.clock)
                for i, number in enumerate(driver.channels):
                    name = device.channel_names[i] if i < len(device.channel_names) else f"{device.name}-{number}"
                    channels.append(Channel(name, driver.channel_kind, device.name, number))
                self.devices.append(RunningDevice(device, DeviceRunner(driver, link, self.clock), simulated))
            self.layout = RigLayout(config.rig.name, channels)
        else:
            self.layout = self.source.layout
        self.assembler: Assembler
        spec = assembler_spec(config.rig.kind) if config.rig.kind != "sensors" else None
        if spec is not None:
            options = spec.options(**config.rig.assembler)
            device_channels = [(d.config.name, d.runner.driver.channels) for d in self.devices]
            self.assembler = spec.build(options, device_channels, config.rig.name)
            self.layout = self.assembler.layout
        else:
            self.assembler = SensorAssembler(self.layout, config.leader or "", config.rig.stale_s)
        self.ring = Ring(config.rig.ring_frames, len(self.layout))
        self.stages: list[Stage] = [s.spec.build(s.options, self.layout) for s in config.stages]
        first = self.stages[0] if self.stages else None
        if isinstance(first, FillsGaps) and isinstance(self.assembler, SharesPrediction):
            # One prediction for both: the fill stage steps its filler on each frame (under the
            # lock, before the assembler makes the next) and the tracker reads it. Only a first
            # stage sees the very positions the tracker measured.
            self.assembler.share_predictor(first.filler)
        self.outputs: list[Output] = [o.spec.build(o.options, self.layout, self.clock) for o in config.outputs]
        self.services: list[Service] = build_services(self)
        for output in self.outputs:
            self._describe_rig_to(output)
            if getattr(output, "accepts_raw", False):
                for running in self.devices:
                    self._tee(running, output)

    def _describe_rig_to(self, output: Output) -> None:
        """Tell an output that records the rig (a take) which devices it has, with their settings."""
        describe = getattr(output, "describe", None)
        if describe is not None:
            describe(self.config.describe_devices())

    def _tee(self, running: RunningDevice, output: Output) -> None:
        name = running.config.name
        raw: Callable[[str, int, bytes], None] = output.raw  # type: ignore[attr-defined]
        runner = running.runner
        runner.link = TeeLink(runner.link, self.clock, lambda t, data: raw(name, t, data))

    # ------------------------------------------------------------------------- the frame path

    def process(self, frame: Frame) -> None:
        """Stages, ring, outputs for one assembled frame (callers hold ``_lock``)."""
        self.frames_in += 1
        for stage in self.stages:
            frame = stage.process(frame, self.ring)
        self.ring.push(frame)
        for output in self.outputs:
            try:
                output.send(frame)
            except Exception:  # one broken sink must not take the others down with it
                self.output_errors += 1
                log.exception("output %s failed on frame %d", output.name, frame.seq)
        self.frames_out += 1
        now = self.clock.now_ns()
        if frame.t_last_byte_ns is not None:
            self.latency.add(now - frame.t_last_byte_ns)
        if self.frames_out % 16 == 0:
            self._rate_marks.append((now, self.frames_out))

    def _emit(self, frame: Frame) -> None:
        with self._lock:
            self.process(frame)

    def _read_device(self, running: RunningDevice) -> None:
        runner = running.runner
        name = running.config.name
        while not self.stop_event.is_set():
            readings = runner.step()
            if readings and not self.live_muted:
                with self._lock:
                    for frame in self.assembler.add(name, readings):
                        self.process(frame)
        runner.close()

    # ---------------------------------------------------------------------------- lifecycle

    def _spawn(self, name: str, target: Callable[[], None]) -> threading.Thread:
        thread = threading.Thread(target=target, name=f"capd-{name}", daemon=True)
        self._threads.append(thread)
        thread.start()
        return thread

    def start(self) -> None:
        """Open outputs, then start every thread; raises ``OutputError`` if an output fails."""
        # A reader woken by its device's bytes waits for the GIL up to the switch interval when
        # another thread runs Python code; CPython's default 5 ms would be the p99 latency.
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL_S))
        # Everything built so far lives as long as the rig: keep the collector from walking it
        # again and again, which would pause the frame path for milliseconds at a time.
        gc.collect()
        gc.freeze()
        opened: list[Output] = []
        try:
            for output in self.outputs:
                output.open()
                opened.append(output)
        except OutputError:
            for output in opened:
                output.close()
            self._close_devices()
            raise
        stop = self.stop_event
        for output in self.outputs:
            work = output.worker()
            if work is not None:
                self._spawn(f"output-{output.name}", lambda work=work: work(stop))  # type: ignore[misc]
        for service in self.services:
            service.open()
            work = service.worker()
            if work is not None:
                self._spawn(f"service-{service.name}", lambda work=work: work(stop))  # type: ignore[misc]
        for running in self.devices:
            simulated = running.simulated
            if simulated is not None and simulated.serve is not None:
                serve = simulated.serve
                self._spawn(f"sim-{running.config.name}", lambda serve=serve: serve(stop))  # type: ignore[misc]
            self._spawn(f"read-{running.config.name}", lambda r=running: self._read_device(r))  # type: ignore[misc]
        if self.source is not None:
            source = self.source
            self._spawn("source", lambda: source.run(stop, self._emit))

    def attach_output(self, output: Output) -> None:
        """Open ``output`` and feed it every frame from now on (the pipeline is running)."""
        self._describe_rig_to(output)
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
        """Stop every thread, close links, outputs, services and simulators; safe to call twice."""
        self.stop_event.set()
        for attached_stop, _ in self._attached.values():
            attached_stop.set()
        self._attached.clear()
        for running in self.devices:
            running.runner.stop()
        for thread in self._threads:
            thread.join(JOIN_TIMEOUT_S)
            if thread.is_alive():
                log.error("thread %s did not stop within %.0f s", thread.name, JOIN_TIMEOUT_S)
        self._threads.clear()
        for output in self.outputs:
            output.close()
        for service in self.services:
            service.close()
        self._close_devices()

    def _close_devices(self) -> None:
        for running in self.devices:
            running.runner.close()
            if running.simulated is not None:
                running.simulated.close()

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
            "devices": [d.runner.status.as_dict() for d in self.devices],
            "outputs": [o.status() for o in self.outputs],
            "services": [s.status() for s in self.services],
            # Rig kinds with counters of their own (the optical rig's per-camera counts).
            "assembler": self.assembler.status() if hasattr(self.assembler, "status") else {},
        }


def _device_text(device: dict[str, Any]) -> str:
    text = f"{device['name']} {device['state']} {device['records']} rec"
    counters = [
        f"{label} {device[key]}"
        for key, label in (
            ("resyncs", "resyncs"),
            ("duplicates", "dups"),
            ("reopens", "reopens"),
            ("device_errors", "unit errors"),
        )
        if device.get(key)
    ]
    if counters:
        text += f" ({', '.join(counters)})"
    if device["state"] != "streaming" and device["last_error"]:
        text += f": {device['last_error']}"
    return text


def _output_texts(outputs: list[dict[str, Any]]) -> list[str]:
    """Only what a person must see: a take being recorded, and outputs in trouble."""
    texts = []
    for output in outputs:
        if output.get("kind") == "take":
            if output.get("recording") or output.get("error"):
                text = f"take {output['frames']} frames"
                if output.get("dropped"):
                    text += f", {output['dropped']} DROPPED"
                if output.get("error"):
                    text += f": {output['error']}"
                texts.append(text)
            continue
        troubled = [
            f"{name} {c['state']}" for name, c in output.get("destinations", {}).items() if c.get("state", "ok") != "ok"
        ]
        if troubled:
            texts.append(f"{output.get('name', output.get('kind'))}: {', '.join(troubled)}")
    return texts


def status_line(status: dict[str, Any]) -> str:
    """The one-line live status: devices and their counters, frames in and out, rate, latency,
    errors, and the outputs that need attention."""
    parts = [_device_text(device) for device in status["devices"]]
    latency = status["latency_ms"]
    latency_text = f"latency {latency['median']:.2f}/{latency['p99']:.2f} ms (median/p99)" if latency else "latency -"
    errors = status["output_errors"] + sum(
        c["errors"] for o in status["outputs"] for c in o.get("destinations", {}).values()
    )
    parts.append(f"frames in {status['frames_in']} out {status['frames_out']} {status['rate_hz']:.1f} Hz")
    parts.append(latency_text)
    parts.append(f"errors {errors}")
    parts.extend(_output_texts(status["outputs"]))
    return " | ".join(parts)

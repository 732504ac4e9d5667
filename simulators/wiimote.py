"""A simulated Wii Remote behind the fake hidapi, seeing the virtual volume; starts no thread itself.

The model answers the output reports of ``drivers.wiimote.protocol``: status requests (after
which, like the real remote, it drops back to buttons-only reports until the host sets the
reporting mode again), LEDs, the IR pixel clock and logic, register writes and reads (each
write acknowledged with a 0x22 report), and the reporting mode. With the camera enabled
(register 0xB00030 = 0x08) it sends one IR report per exposure at 100 Hz in the IR mode written
to 0xB00033, every remote of a rig exposing on the same grid of the clock. The camera finds at
most four dots, merges markers that project closer than a dot's size, reports integer pixels,
mirrored in X as the remote does, and loses dots at the edge of its view.

``start(params, clock)`` (``sim://wiimote?camera=N&cameras=3``) puts one remote of a ring
around a moving four-marker rigid body on its own fake HID bus and returns the driver's link.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping

import numpy as np

from capd.clock import Clock
from capd.drivers.links.hid import HidLink
from capd.drivers.wiimote import protocol as wii
from capd.errors import ProtocolError
from capd.optical.camera import Camera, Intrinsics
from capd.simulators import SimulatedDevice
from capd.simulators.exposures import ExposureGrid
from capd.simulators.fakehid import FakeHidBus, FakeHidModel
from capd.simulators.volume import RigidBodyPath, Volume, ring_of_cameras

PRODUCT = 0x0306
RATE_HZ = 100.0
LENS = Intrinsics.from_fov(wii.IR_WIDTH, wii.IR_HEIGHT, 33.0)
BODY = np.array([[0.0, 0.0, 0.0], [0.16, 0.0, 0.0], [0.0, 0.22, 0.0], [0.06, 0.09, 0.12]])
IR_REPORTS = {wii.IN_EXTENDED_IR, wii.IN_BASIC_IR_ACCEL, wii.IN_BASIC_IR_EXT, wii.IN_FULL_A}
AT_REST = (512, 512, 616)  # raw accelerometer, lying still


def remotes(count: int) -> list[Camera]:
    """``count`` Wii Remotes on a 1.6 m circle round the rigid body's path, 1.8 m up."""
    return ring_of_cameras(count, LENS, centre=(0.0, 0.0, 1.2), radius_m=1.6, height_m=1.8, prefix="wii")


class WiimoteRemote(FakeHidModel):
    """One Wii Remote: the remote's half of the protocol."""

    def __init__(self, volume: Volume, camera_index: int, clock: Clock, *, serial: str, status_every_s: float = 0.0):
        super().__init__(wii.VENDOR, PRODUCT, serial)
        self.volume = volume
        self.camera_index = camera_index
        self.clock = clock
        self.status_every_s = status_every_s
        self.registers: dict[int, int] = {}
        self.leds = 0
        self.pixel_clock = False
        self.logic = False
        self.mode = 0x30
        self.reports_sent = 0
        self.exposures = ExposureGrid(clock, RATE_HZ)
        self._next_status_ns: int | None = None
        self._lock = threading.Lock()

    @property
    def camera_on(self) -> bool:
        return self.pixel_clock and self.logic and self.registers.get(wii.REG_IR_CONTROL) == 0x08

    def _status(self) -> bytes:
        flags = (wii.STATUS_IR_ON if self.camera_on else 0) | (self.leds << 4)
        return wii.encode_input(wii.StatusReport(0, flags, 0xC8))

    def on_output(self, report: bytes) -> None:
        try:
            command = wii.decode_output(report)
        except ProtocolError:
            return
        with self._lock:
            self._act(command)

    def _act(self, command: wii.OutputReport) -> None:
        if isinstance(command, wii.StatusRequest):
            self.mode = 0x30  # the remote forgets its reporting mode after a status report
            self.send(self._status())
        elif isinstance(command, wii.SetLeds):
            self.leds = command.leds
        elif isinstance(command, wii.IrPixelClock | wii.IrLogic):
            if isinstance(command, wii.IrPixelClock):
                self.pixel_clock = command.enable
            else:
                self.logic = command.enable
            if command.ack:
                self.send(wii.encode_input(wii.Ack(0, wii.encode_output(command)[0], 0)))
        elif isinstance(command, wii.WriteMemory):
            for offset, value in enumerate(command.data):
                self.registers[command.address + offset] = value
            self.send(wii.encode_input(wii.Ack(0, wii.OUT_WRITE, 0)))
        elif isinstance(command, wii.ReadMemory):
            size = min(command.size, 16)
            data = bytes(self.registers.get(command.address + i, 0) for i in range(size))
            self.send(wii.encode_input(wii.ReadReply(0, max(size, 1), 0, command.address & 0xFFFF, data)))
        elif isinstance(command, wii.SetReportMode):
            self.mode = command.mode

    def dots(self, t_ns: int) -> list[wii.Dot | None]:
        """What the camera finds at ``t_ns``: up to four dots, raw (mirrored X), empty slots None."""
        blobs = self.volume.observe(self.camera_index, t_ns / 1e9)
        found: list[wii.Dot | None] = []
        for (u, v), size in zip(blobs.pixels[: wii.MAX_DOTS], blobs.sizes[: wii.MAX_DOTS], strict=False):
            x, y = round(u), round(v)
            if 0 <= x < wii.IR_WIDTH and 0 <= y < wii.IR_HEIGHT:
                area = max(1, min(15, round(size)))
                found.append(wii.Dot(wii.IR_WIDTH - 1 - x, y, area, (0, 0, 0, 0), min(255, 40 * area)))
        return found + [None] * (wii.MAX_DOTS - len(found))

    def reports_at(self, t_ns: int) -> list[bytes]:
        """The input reports of one exposure in the current reporting mode."""
        dots = self.dots(t_ns)
        mode = self.mode
        if mode == wii.IN_EXTENDED_IR:
            plain = [None if d is None else wii.Dot(d.x, d.y, d.size) for d in dots]
            return [wii.encode_input(wii.IrReport(mode, 0, tuple(plain), accel=AT_REST))]
        if mode in (wii.IN_BASIC_IR_ACCEL, wii.IN_BASIC_IR_EXT):
            plain = [None if d is None else wii.Dot(d.x, d.y) for d in dots]
            accel = AT_REST if mode == wii.IN_BASIC_IR_ACCEL else None
            extension = bytes(6 if accel else 9)
            return [wii.encode_input(wii.IrReport(mode, 0, tuple(plain), accel=accel, extension=extension))]
        if mode == wii.IN_FULL_A:
            first = wii.IrReport(wii.IN_FULL_A, 0, tuple(dots[:2]), accel_byte=0x80)
            second = wii.IrReport(wii.IN_FULL_B, 0, tuple(dots[2:]), accel_byte=0x80)
            return [wii.encode_input(first), wii.encode_input(second)]
        return [bytes([0x30, 0, 0])]

    def serve_once(self, stop: threading.Event | None = None) -> None:
        """Wait for the next exposure on the clock's grid and send its reports."""
        exposure = self.exposures.wait_next(stop)
        if exposure is None:
            return
        with self._lock:
            if self.opened_by is None:
                return
            if self.status_every_s > 0:
                if self._next_status_ns is None:
                    self._next_status_ns = exposure + round(self.status_every_s * 1e9)
                elif exposure >= self._next_status_ns:
                    self._next_status_ns = exposure + round(self.status_every_s * 1e9)
                    self.mode = 0x30
                    self.send(self._status())
            reports = self.reports_at(exposure) if (self.camera_on or self.mode not in IR_REPORTS) else []
        for report in reports:
            self.send(report)
            self.reports_sent += 1

    def serve(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set (the pipeline runs this on a thread of its own)."""
        while not stop.is_set():
            self.serve_once(stop)

    def has_output(self) -> bool:
        return self.pending() > 0


def volume_for(params: Mapping[str, str]) -> Volume:
    """The ring of remotes round a moving four-marker body that a ``sim://wiimote`` URL describes."""
    count = int(params.get("cameras", "3"))
    return Volume(
        RigidBodyPath(BODY, labels=["m1", "m2", "m3", "m4"]),
        remotes(count),
        noise_px=float(params.get("noise_px", "0.15")),
        dropout=float(params.get("dropout", "0.0")),
        seed=int(params.get("seed", "0")),
    )


def start(params: Mapping[str, str], clock: Clock) -> SimulatedDevice:
    """One remote (``camera`` = 1..``cameras``) of the ring, on a fake HID bus of its own."""
    volume = volume_for(params)
    index = int(params.get("camera", "1")) - 1
    if not 0 <= index < len(volume.cameras):
        raise ValueError(f"camera must be 1-{len(volume.cameras)}")
    remote = WiimoteRemote(
        volume,
        index,
        clock,
        serial=f"00:19:1d:00:00:{index + 1:02x}",
        status_every_s=float(params.get("status_every_s", "0")),
    )
    bus = FakeHidBus([remote])
    link = HidLink(wii.VENDOR, PRODUCT, remote.serial, factory=bus.factory)
    return SimulatedDevice(link=link, serve=remote.serve, close=remote.unplug, unit=remote)

"""The TrackIR / SmartNav driver: starts the camera and turns its frames into exposures; opens nothing.

Configuring follows linuxtrack's order: video off, ask the status, refuse a camera without its
firmware (capd never ships nor uploads NaturalPoint's), reload the configuration when the camera
asks for it, LEDs, flush, video on. Each frame's stripes are joined into blobs (pixels, sub-pixel
weighted centroids); the packet counter is kept as the device sequence and gaps in it counted.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from capd.clock import Clock
from capd.drivers.lifecycle import DeviceIO, DeviceStatus, Driver, Family, UsbId
from capd.drivers.links import Link
from capd.drivers.trackir import protocol as tir
from capd.errors import DeviceError, Problem
from capd.frame import CameraExposure, ChannelKind, Reading


@dataclass(frozen=True)
class TrackIROptions:
    """The ``[[device]]`` keys of a TrackIR camera (beside ``name``, ``driver`` and ``link``)."""

    leds: bool = True  # the camera's IR illumination LEDs (the blue/green status LEDs stay off)
    watchdog_s: float = 0.5
    answer_timeout_s: float = 0.5
    config_timeout_s: float = 2.0  # how long to poll for "configuration ready" after a reload
    max_blobs: int = 64  # an exposure with more is counted as flooded (the assembler drops it)

    def check(self) -> list[Problem]:
        if self.watchdog_s <= 0 or self.answer_timeout_s <= 0 or self.max_blobs < 1:
            return [Problem("watchdog_s", "watchdog_s, answer_timeout_s and max_blobs must be positive")]
        return []


IR_LEDS = 0x80  # bit of the IR illuminators in the LED command (status LEDs are 0x10-0x40)


class TrackIRDriver(Driver):
    family = "trackir"
    channel_kind = ChannelKind.MARKER

    def __init__(self, name: str, options: TrackIROptions, clock: Clock) -> None:
        super().__init__(name, clock)
        self.options = options
        self.decoder = tir.PacketDecoder()
        self._last_counter: int | None = None
        # The blob kernel (numba) only when a camera is read, not when `capd devices` lists the
        # families; compiled (or loaded from the cache) now, not on the first frame.
        from capd.drivers.trackir import blobs  # noqa: PLC0415

        blobs.warm_up()
        self._stripes_to_blobs = blobs.stripes_to_blobs

    @property
    def channels(self) -> list[int]:
        return [0]

    @property
    def watchdog_s(self) -> float:
        return self.options.watchdog_s

    def _status(self, io: DeviceIO) -> tir.Status | None:
        io.write(tir.GET_STATUS)
        reply = io.expect(self.decoder, lambda p: isinstance(p, tir.Status), self.options.answer_timeout_s)
        return reply if isinstance(reply, tir.Status) else None

    def configure(self, io: DeviceIO, status: DeviceStatus) -> None:
        product = getattr(io.link, "product", None)
        if product in tir.OBFUSCATED_PRODUCTS:
            raise DeviceError(f"{io.link.description} is a TrackIR 5 v3, whose scrambled commands capd does not speak")
        status.model = tir.PRODUCTS.get(product, "TrackIR") if isinstance(product, int) else "TrackIR"
        io.write(tir.VIDEO_OFF)
        io.link.discard_input()
        reply = self._status(io)
        if reply is None:
            raise DeviceError(
                f"no status reply from the camera on {io.link.description}: unplug it and plug it back in, "
                "and check that no other program (the vendor's software, linuxtrack) has it open"
            )
        if not reply.firmware_loaded:
            raise DeviceError(
                f"camera on {io.link.description} has no firmware loaded; capd does not ship or upload "
                "NaturalPoint's firmware (load it with the vendor's or linuxtrack's tools first)"
            )
        if reply.config_state == tir.CONFIG_NEEDS_RELOAD:
            io.write(tir.CONFIG_RELOAD)
            deadline = self.clock.now_ns() + round(self.options.config_timeout_s * 1e9)
            while reply is not None and reply.config_state != tir.CONFIG_READY and self.clock.now_ns() < deadline:
                io.wait(0.05)
                reply = self._status(io)
        if reply is None or reply.config_state != tir.CONFIG_READY:
            said = "stopped answering" if reply is None else "still reports its configuration not ready"
            raise DeviceError(
                f"camera on {io.link.description} {said} {self.options.config_timeout_s:g} s after capd asked it to "
                "reload it: unplug it and plug it back in, or raise config_timeout_s"
            )
        status.extra["firmware_checksum"] = f"{reply.checksum:04x}"
        io.write(tir.leds_command(IR_LEDS if self.options.leds else 0, IR_LEDS))
        io.write(tir.FIFO_FLUSH)
        io.write(tir.VIDEO_ON)
        self._last_counter = None
        status.extra.setdefault("frames_lost", 0)
        status.extra.setdefault("flooded", 0)

    def resync(self, io: DeviceIO) -> None:
        io.link.discard_input()
        io.write(tir.VIDEO_ON)  # a camera that stopped streaming (a USB hiccup) starts again

    def decode(self, data: bytes, t_host_ns: int, status: DeviceStatus) -> Sequence[Reading]:
        garbage, resyncs = self.decoder.garbage_bytes, self.decoder.resyncs
        packets = self.decoder.feed(data)
        status.garbage_bytes += self.decoder.garbage_bytes - garbage
        status.resyncs += self.decoder.resyncs - resyncs
        readings: list[Reading] = []
        for packet in packets:
            status.records += 1
            if not isinstance(packet, tir.Frame):
                continue
            if self._last_counter is not None and packet.subtype == tir.SUBTYPE_STRIPES8:
                skipped = (packet.counter - self._last_counter - 1) % 256
                status.extra["frames_lost"] = int(status.extra.get("frames_lost", 0)) + skipped
            self._last_counter = packet.counter
            blobs = self._stripes_to_blobs(packet.table)
            if len(blobs) > self.options.max_blobs:
                status.extra["flooded"] = int(status.extra.get("flooded", 0)) + 1
                status.last_error = (
                    f"{len(blobs)} blobs in one frame (more than {self.options.max_blobs}): reflections?"
                )
            readings.append(CameraExposure(self.name, t_host_ns, blobs, device_seq=packet.counter))
        return readings

    def silence_message(self, link: Link, seconds: float, garbage: bool) -> str:
        return f"no frames from the TrackIR on {link.description} in {seconds:g} s (video off, or unplugged?)"


FRAME_RATE_HZ = 120.0  # the TrackIR 4 and 5 expose at 120 frames per second (the simulator too)

FAMILY = Family(
    name="trackir",
    options=TrackIROptions,
    serial_defaults=None,
    build=TrackIRDriver,
    simulator="capd.simulators.trackir",
    usb_ids=tuple(
        UsbId(tir.VENDOR, p, m, "NaturalPoint (TrackIR, SmartNav, OptiTrack)") for p, m in tir.PRODUCTS.items()
    ),
    description="NaturalPoint TrackIR 4/5 and SmartNav IR cameras, USB (firmware loaded beforehand)",
    nominal_rate_hz=lambda options: FRAME_RATE_HZ,
)

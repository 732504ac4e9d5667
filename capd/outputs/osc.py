"""The OSC output in capd's own schema: frames to UDP destinations; not the VMC profile.

Schema version 1 (documented address by address in the README):

* ``/capd/<rig>/frame ,ihhf``: sequence, host time (ns, monotonic), device time (ns, -1 if
  none), latency so far (ms, last byte in → this message encoded);
* ``/capd/<rig>/sensor/<channel> ,fffffffiif``: x y z (m), qx qy qz qw, valid, filled, residual;
* ``/capd/<rig>/marker/<channel> ,fffiif``: x y z (m), valid, filled, residual.

Each frame is one bundle timetagged with the frame's time (or "immediately"), split so no
datagram exceeds ``payload`` bytes. Sends are non-blocking: a datagram the kernel will not take
now is dropped and counted (the next frame supersedes it), and a destination that refuses
(ICMP port unreachable) is counted, never fatal.
"""

from __future__ import annotations

import errno
import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

from capd.clock import Clock
from capd.errors import OutputError, Problem
from capd.frame import ChannelKind, Frame, RigLayout
from capd.osc import IMMEDIATELY, MessageTemplate, ntp_timetag, split_into_bundles
from capd.outputs import OutputSpec

SCHEMA_VERSION = 1


def parse_destination(text: str) -> tuple[str, int]:
    """``HOST:PORT`` or ``[V6HOST]:PORT`` into (host, port); ``ValueError`` when malformed."""
    host, sep, port_text = text.rpartition(":")
    if not sep or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    return host.strip("[]"), int(port_text)


@dataclass(frozen=True)
class OscOptions:
    """The ``[[output]]`` keys of ``kind = "osc"``."""

    destinations: list[str] = field(default_factory=lambda: ["127.0.0.1:9000"])
    payload: int = 1472
    timetag: Literal["frame", "immediate"] = "frame"

    def check(self) -> list[Problem]:
        problems = []
        for i, text in enumerate(self.destinations):
            try:
                parse_destination(text)
            except ValueError as exc:
                problems.append(Problem(f"destinations[{i}]", str(exc)))
        if not 64 <= self.payload <= 65507:
            problems.append(Problem("payload", f"expected 64-65507 bytes, got {self.payload}"))
        return problems


@dataclass
class DestinationCounters:
    datagrams: int = 0
    bytes: int = 0
    dropped: int = 0  # the socket buffer was full
    refused: int = 0  # ICMP port unreachable: nobody listens there (yet)
    errors: int = 0
    last_error: str | None = None


class FrameEncoder:
    """capd-schema datagrams for one rig's frames, from templates built once per channel."""

    def __init__(self, layout: RigLayout, payload: int) -> None:
        rig = layout.name
        self.payload = payload
        self.frame_template = MessageTemplate(f"/capd/{rig}/frame", "ihhf")
        self.channel_templates: list[tuple[MessageTemplate, bool]] = []
        for channel in layout.channels:
            if channel.kind is ChannelKind.MARKER:
                template = MessageTemplate(f"/capd/{rig}/marker/{channel.name}", "fffiif")
            else:
                template = MessageTemplate(f"/capd/{rig}/sensor/{channel.name}", "fffffffiif")
            if template.size + 20 > payload:
                raise OutputError(f"OSC payload of {payload} bytes cannot carry {template.address}")
            self.channel_templates.append((template, channel.kind is not ChannelKind.MARKER))

    def messages(self, frame: Frame, latency_ms: float) -> list[bytes]:
        out = [self.frame_template.pack(
            frame.seq & 0x7FFFFFFF, frame.t_host_ns,
            -1 if frame.t_device_ns is None else frame.t_device_ns, latency_ms)]
        positions = frame.positions.tolist()
        rotations = frame.rotations.tolist()
        valid = frame.valid.tolist()
        filled = frame.filled.tolist()
        residual = frame.residual.tolist()
        for index, (template, oriented) in enumerate(self.channel_templates):
            x, y, z = positions[index]
            if oriented:
                qx, qy, qz, qw = rotations[index]
                out.append(template.pack(x, y, z, qx, qy, qz, qw, valid[index], filled[index], residual[index]))
            else:
                out.append(template.pack(x, y, z, valid[index], filled[index], residual[index]))
        return out

    def datagrams(self, frame: Frame, timetag: int, latency_ms: float) -> list[bytes]:
        return split_into_bundles(timetag, self.messages(frame, latency_ms), self.payload)


class OscOutput:
    """Frames to every destination, one bundle (or a few, split) per frame, never blocking."""

    def __init__(self, options: OscOptions, layout: RigLayout, clock: Clock, name: str = "osc") -> None:
        self.name = name
        self.options = options
        self.clock = clock
        self.encoder = FrameEncoder(layout, options.payload)
        self.destinations = [parse_destination(d) for d in options.destinations]
        self.counters = {f"{h}:{p}": DestinationCounters() for h, p in self.destinations}
        self._addresses: list[tuple[socket.socket, Any, DestinationCounters]] = []
        self._sockets: dict[int, socket.socket] = {}
        self.frames = 0
        self._wall_offset_ns = clock.wall_ns() - clock.now_ns()

    def open(self) -> None:
        for host, port in self.destinations:
            try:
                family, _, _, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
            except socket.gaierror as exc:
                raise OutputError(f"OSC destination {host}:{port}: {exc}") from exc
            sock = self._sockets.get(family)
            if sock is None:
                sock = socket.socket(family, socket.SOCK_DGRAM)
                sock.setblocking(False)
                self._sockets[family] = sock
            self._addresses.append((sock, address, self.counters[f"{host}:{port}"]))

    def send(self, frame: Frame) -> None:
        now = self.clock.now_ns()
        arrived = frame.t_last_byte_ns if frame.t_last_byte_ns is not None else frame.t_host_ns
        latency_ms = (now - arrived) / 1e6
        if self.options.timetag == "frame":
            timetag = ntp_timetag(frame.t_host_ns + self._wall_offset_ns)
        else:
            timetag = IMMEDIATELY
        datagrams = self.encoder.datagrams(frame, timetag, latency_ms)
        for sock, address, counters in self._addresses:
            for datagram in datagrams:
                try:
                    sock.sendto(datagram, address)
                except BlockingIOError:
                    counters.dropped += 1
                except ConnectionRefusedError:
                    counters.refused += 1
                except OSError as exc:
                    counters.errors += 1
                    if exc.errno != errno.ECONNREFUSED:
                        counters.last_error = str(exc)
                else:
                    counters.datagrams += 1
                    counters.bytes += len(datagram)
        self.frames += 1

    def worker(self) -> Callable[[threading.Event], None] | None:
        return None

    def status(self) -> dict[str, Any]:
        return {
            "kind": "osc",
            "frames": self.frames,
            "destinations": {name: vars(c).copy() for name, c in self.counters.items()},
        }

    def close(self) -> None:
        for sock in self._sockets.values():
            sock.close()
        self._sockets.clear()
        self._addresses.clear()


def _build(options: OscOptions, layout: RigLayout, clock: Clock) -> OscOutput:
    return OscOutput(options, layout, clock)


SPEC = OutputSpec(kind="osc", options=OscOptions, build=_build)

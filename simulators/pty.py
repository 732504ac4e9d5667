"""Serving a simulated serial unit on a pseudo-terminal; the line, not the unit.

The server owns the pty's master side and moves bytes between it and a pure ``SerialModel``
at the model's pace. Like a real line, it garbles both directions when the host's port is set
to another baud rate than the unit's (the pty carries the termios speed the host chose), so a
driver at the wrong rate sees junk, not silence. ``link_path`` keeps a stable symlink to the
current pty, as udev's ``/dev/serial/by-id`` names do, so a dropped line can come back under
the same name.
"""

from __future__ import annotations

import contextlib
import os
import select
import termios
import threading
import tty
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from capd.clock import Clock
from capd.drivers.links.serial import SerialLink
from capd.drivers.wire import SerialSettings
from capd.simulators import SimulatedDevice

if TYPE_CHECKING:
    from capd.simulators.faults import FaultableModel

_SPEEDS = {
    getattr(termios, f"B{rate}"): rate
    for rate in (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)
    if hasattr(termios, f"B{rate}")
}


class SerialModel(Protocol):
    """A simulated unit's side of a serial line."""

    baud: int

    def receive(self, data: bytes, now_ns: int) -> None: ...

    def poll(self, now_ns: int) -> bytes: ...

    def next_event_ns(self) -> int | None: ...


def garble(data: bytes) -> bytes:
    """What bytes sent at one baud rate look like read at another: framing junk."""
    return bytes(((b * 7) ^ 0xA5) & 0xFF for b in data)


class PtyServer:
    """One simulated unit on one pseudo-terminal."""

    def __init__(self, model: SerialModel, clock: Clock, link_path: Path | None = None) -> None:
        self.model = model
        self.clock = clock
        self.link_path = link_path
        self._master = -1
        self._slave = -1
        self.device_path = ""
        self.bytes_out = 0
        self.open()

    def open(self) -> str:
        """Create the pty (again, after ``hang_up``); return the path the host opens."""
        master, slave = os.openpty()
        tty.setraw(slave)
        attributes = termios.tcgetattr(slave)
        baud_constant = {v: k for k, v in _SPEEDS.items()}.get(self.model.baud)
        if baud_constant is not None:
            attributes[4] = attributes[5] = baud_constant
            termios.tcsetattr(slave, termios.TCSANOW, attributes)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.device_path = os.ttyname(slave)
        if self.link_path is not None:
            temporary = self.link_path.with_name(self.link_path.name + ".new")
            with contextlib.suppress(FileNotFoundError):
                temporary.unlink()
            temporary.symlink_to(self.device_path)
            temporary.replace(self.link_path)
        return self.path

    @property
    def path(self) -> str:
        return self.link_path.as_posix() if self.link_path else self.device_path

    def hang_up(self) -> None:
        """Drop the line: close the pty so the host's reads fail, as an unplugged cable does."""
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1
        if self.link_path is not None:
            with contextlib.suppress(FileNotFoundError):
                self.link_path.unlink()

    close = hang_up

    def _line_matches(self) -> bool:
        try:
            speed = termios.tcgetattr(self._slave)[4]
        except termios.error:
            return True
        return _SPEEDS.get(speed, self.model.baud) == self.model.baud

    def serve_once(self, max_wait_s: float) -> None:
        """Move bytes both ways once, waiting at most ``max_wait_s`` for the host or the model."""
        now = self.clock.now_ns()
        due = self.model.next_event_ns()
        wait = max_wait_s if due is None else min(max_wait_s, max(0.0, (due - now) / 1e9))
        readable, _, _ = select.select([self._master], [], [], wait)
        now = self.clock.now_ns()
        if readable:
            try:
                data = os.read(self._master, 4096)
            except OSError:
                data = b""
            if data:
                self.model.receive(data if self._line_matches() else garble(data), now)
        out = self.model.poll(now)
        if out:
            try:
                os.write(self._master, out if self._line_matches() else garble(out))
                self.bytes_out += len(out)
            except BlockingIOError:
                pass  # the host is not reading and the pty buffer is full: the unit's bytes are lost

    def serve(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set (the pipeline runs this on a thread of its own)."""
        while not stop.is_set():
            if self._master < 0:
                stop.wait(0.02)  # the line is down until ``open`` brings it back
                continue
            try:
                self.serve_once(0.05)
            except (OSError, ValueError):
                continue  # the line was hung up under us; the next turn sees it


def serve_on_pty(
    model: SerialModel, clock: Clock, defaults: SerialSettings, link_path: str | None = None
) -> SimulatedDevice:
    """A running ``PtyServer`` for ``model`` and a serial link to it at the unit's settings."""
    server = PtyServer(model, clock, Path(link_path) if link_path else None)
    settings = SerialSettings(model.baud, defaults.bytesize, defaults.parity, defaults.stopbits, defaults.rtscts)
    link = SerialLink(server.path, settings)
    return SimulatedDevice(link=link, serve=server.serve, close=server.close, path=server.path)


def serve_started(
    model: FaultableModel, params: Mapping[str, str], clock: Clock, defaults: SerialSettings
) -> SimulatedDevice:
    """``model`` moving from now, with the faults ``params`` name, served on a new pty (a stable
    symlink at ``params["link"]`` when given): a serial simulator's ``start``."""
    from capd.simulators.faults import started  # noqa: PLC0415 - that module imports this one

    return serve_on_pty(started(model, params, clock), clock, defaults, params.get("link"))

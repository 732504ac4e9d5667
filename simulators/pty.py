"""Serving a simulated serial unit on a pseudo-terminal; the line, not the unit.

The server owns the pty's master side and moves bytes between it and a pure ``SerialModel``
at the model's pace. Like a real line, it garbles both directions when the host's port is set
to another baud rate than the unit's (the pty carries the termios speed the host chose), so a
driver at the wrong rate sees junk, not silence. ``link_path`` keeps a stable symlink to the
current pty, as udev's ``/dev/serial/by-id`` names do, so a dropped line can come back under
the same name.

A unit never takes back bytes it has put on the line; when the host does not read and the
pty (about 20 KiB here) is full, the bytes it cannot take are lost, as on a real port whose
kernel buffers are full (those hold 640 KiB on current kernels: a pty loses sooner). The
server counts them (``bytes_lost``) and how late it wrote (``most_late_ns``, ``late_writes``:
after the model said the bytes were out), with the bytes lost in those late writes apart
(``bytes_lost_late``): a simulator that fell behind and wrote a backlog at once is the
simulator's loss, not the host's. ``serve_together`` serves several units from one thread
(one ``select`` over all their lines), as a simulator process standing in for a rack of
units does: threads would only hand the interpreter to each other.
standing in for a rack of units does.
"""

from __future__ import annotations

import contextlib
import os
import select
import termios
import threading
import tty
from collections.abc import Mapping, Sequence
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


LATE_NS = 2_000_000  # a write this long after its bytes were out on the simulated line is late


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
        self.bytes_out = 0  # taken by the pty
        self.bytes_lost = 0  # refused by a full pty: the host did not read them in time
        self.bytes_lost_late = 0  # of those, refused in late writes
        self.late_writes = 0
        self.most_late_ns = 0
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

    @property
    def is_open(self) -> bool:
        return self._master >= 0

    def fileno(self) -> int:
        return self._master

    def serve_once(self, max_wait_s: float) -> None:
        """Move bytes both ways once, waiting at most ``max_wait_s`` for the host or the model."""
        exchange_once([self], max_wait_s)

    def exchange(self, readable: bool, due_ns: int | None, now_ns: int) -> None:
        """Take what the host sent (``readable``), then write what the model has put on the line
        by ``now_ns`` (due, by the model, at ``due_ns``)."""
        if readable:
            try:
                data = os.read(self._master, 4096)
            except OSError:
                data = b""
            if data:
                self.model.receive(data if self._line_matches() else garble(data), now_ns)
        out = self.model.poll(now_ns)
        if not out:
            return
        late_ns = now_ns - due_ns if due_ns is not None else 0
        try:
            written = os.write(self._master, out if self._line_matches() else garble(out))
        except BlockingIOError:
            written = 0  # the host is not reading and the pty is full
        self.bytes_out += written
        self.bytes_lost += len(out) - written
        self.most_late_ns = max(self.most_late_ns, late_ns)
        if late_ns > LATE_NS:
            self.late_writes += 1
            self.bytes_lost_late += len(out) - written

    def serve(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set (the pipeline runs this on a thread of its own)."""
        serve_together([self], stop)


def exchange_once(servers: Sequence[PtyServer], max_wait_s: float) -> None:
    """Move bytes both ways once on each of ``servers`` (open ones, on one clock), waiting at
    most ``max_wait_s`` for a host or a model's next event."""
    clock = servers[0].clock
    now = clock.now_ns()
    due = [server.model.next_event_ns() for server in servers]
    soonest = min((t for t in due if t is not None), default=None)
    wait = max_wait_s if soonest is None else min(max_wait_s, max(0.0, (soonest - now) / 1e9))
    readable, _, _ = select.select(servers, [], [], wait)
    now = clock.now_ns()
    for server, due_ns in zip(servers, due, strict=True):
        server.exchange(server in readable, due_ns, now)


def serve_together(servers: Sequence[PtyServer], stop: threading.Event) -> None:
    """Serve ``servers`` from this thread until ``stop`` is set; a hung-up line is left out
    until ``open`` brings it back."""
    while not stop.is_set():
        live = [server for server in servers if server.is_open]
        if not live:
            stop.wait(0.02)  # every line is down
            continue
        try:
            exchange_once(live, 0.05)
        except (OSError, ValueError):
            continue  # a line was hung up under us; the next turn sees it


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

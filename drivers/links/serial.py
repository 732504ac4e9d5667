"""The serial link on pyserial: a real port, a pty, or pyserial's loop/socket/spy URLs; no protocol.

pyserial's exceptions are translated into ``LinkError``/``LinkClosed`` here and nowhere else.

A port is opened exclusively (pyserial's ``exclusive`` lock, and ``TIOCEXCL`` against programs
that do not lock), so a second capd on the same port is refused with a sentence naming it rather
than splitting the unit's bytes with the first (``LinkBusy``, naming the program that holds it
where ``/proc`` shows it). Root opens a port past another program's ``TIOCEXCL``, so the flag is
read first (``TIOCGEXCL``) and a port another process holds with it is refused all the same; capd
clears its own flag when it closes, since a pseudo-terminal keeps it while its master lives.
A port that vanished (its device node gone: a
USB adapter pulled, a pseudo-terminal closed) is reopened only as the same device: through the
stable name it was given (a ``/dev/serial/by-id`` name or another symlink), or through the by-id
name its node had; a bare node such as ``/dev/pts/5`` is not reopened, because the kernel hands
that name to the next program that asks for a terminal.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import select
import struct
import termios
from pathlib import Path

import serial

from capd.drivers.links import query_params
from capd.drivers.links.holders import describe_holders, port_holders
from capd.drivers.wire import SerialSettings
from capd.errors import ConfigError, LinkBusy, LinkClosed, LinkError, Problem

BY_ID = Path("/dev/serial/by-id")
READ_SIZE = 65536  # more than any unit sends between two reads
_PARITY = {"N": serial.PARITY_NONE, "E": serial.PARITY_EVEN, "O": serial.PARITY_ODD}
_QUERY_KEYS = {"baud", "bytesize", "parity", "stopbits", "rtscts"}
TIOCGEXCL = getattr(termios, "TIOCGEXCL", 0x80045440)  # Linux's _IOR('T', 0x40, int); not in every termios


def _settings_from_query(url: str, defaults: SerialSettings) -> SerialSettings:
    params = query_params(url)
    problems = [Problem(k, "unknown serial parameter") for k in params if k not in _QUERY_KEYS]
    try:
        baud = int(params.get("baud", defaults.baud))
        bytesize = int(params.get("bytesize", defaults.bytesize))
        stopbits = int(params.get("stopbits", defaults.stopbits))
    except ValueError:
        problems.append(Problem("baud", "baud, bytesize and stopbits must be integers"))
        baud, bytesize, stopbits = defaults.baud, defaults.bytesize, defaults.stopbits
    parity = params.get("parity", defaults.parity).upper()
    if parity not in _PARITY:
        problems.append(Problem("parity", f"expected N, E or O, got {parity!r}"))
    if bytesize not in (7, 8) or stopbits not in (1, 2):
        problems.append(Problem("bytesize", "bytesize must be 7 or 8 and stopbits 1 or 2"))
    rtscts = params.get("rtscts", "1" if defaults.rtscts else "0") in ("1", "true", "yes")
    if problems:
        raise ConfigError(url, problems)
    return SerialSettings(baud, bytesize, parity, stopbits, rtscts)  # type: ignore[arg-type]


def by_id_names(directory: Path = BY_ID) -> dict[str, list[str]]:
    """Each device node's stable names: ``{"/dev/ttyUSB0": ["/dev/serial/by-id/usb-FTDI_…"]}``."""
    names: dict[str, list[str]] = {}
    try:
        entries = sorted(directory.iterdir())
    except OSError:
        return names
    for entry in entries:
        names.setdefault(os.path.realpath(entry), []).append(str(entry))
    return names


class SerialLink:
    """A pyserial port opened from a URL with the family's default line settings."""

    def __init__(self, port_url: str, settings: SerialSettings) -> None:
        self.port_url = port_url
        self.settings = settings
        self.description = f"{port_url} at {settings.baud} baud"
        self._port: serial.Serial | None = None
        self._local = "://" not in port_url  # a device node, not one of pyserial's URL handlers
        self._stable = self._local and os.path.islink(port_url)  # a name that follows the device
        self._aliases: list[str] = []  # the by-id names of the node, found at the first open
        self._vanished = False

    @classmethod
    def from_url(cls, url: str, defaults: SerialSettings) -> SerialLink:
        settings = _settings_from_query(url, defaults)
        base = url.split("?", 1)[0]
        port_url = base.removeprefix("serial://") if base.startswith("serial://") else base
        return cls(port_url, settings)

    def _path_to_open(self) -> str:
        """Where the device is now: the configured name, unless it vanished from under a bare node."""
        if not self._vanished or self._stable:
            return self.port_url
        for alias in self._aliases:
            if os.path.exists(alias):
                return alias
        if self._aliases:
            raise LinkError(f"{self.port_url} is gone; waiting for {self._aliases[0]} to come back")
        raise LinkError(
            f"{self.port_url} vanished and is not reopened: that name may now be another program's "
            "terminal; name the unit by a stable path (/dev/serial/by-id/..., or a symlink) for capd "
            "to follow it back, or restart capd"
        )

    def open(self) -> None:
        if self._port is not None:
            return
        path = self._path_to_open()
        try:
            port = serial.serial_for_url(path, do_not_open=True)
            port.baudrate = self.settings.baud
            port.bytesize = self.settings.bytesize
            port.parity = _PARITY[self.settings.parity]
            port.stopbits = self.settings.stopbits
            port.rtscts = self.settings.rtscts
            port.timeout = 0
            port.exclusive = self._local
            port.open()
        except (serial.SerialException, OSError, ValueError) as exc:
            if "exclusively lock" in str(exc) or getattr(exc, "errno", None) == errno.EBUSY:
                raise LinkBusy(self._busy_message(path)) from exc
            raise LinkError(f"cannot open {self.port_url}: {exc}") from exc
        descriptor = getattr(port, "fd", None) if self._local else None
        if descriptor is not None:
            try:
                held = struct.unpack("i", fcntl.ioctl(descriptor, TIOCGEXCL, bytes(4)))[0] != 0
                if held and port_holders(path):
                    raise OSError(errno.EBUSY, "held exclusively by another program")
                fcntl.ioctl(descriptor, termios.TIOCEXCL)
            except OSError as exc:
                port.close()
                if exc.errno == errno.EBUSY:
                    raise LinkBusy(self._busy_message(path)) from exc
                raise LinkError(f"cannot open {self.port_url}: {exc}") from exc
        if self._local and not self._aliases:
            self._aliases = by_id_names().get(os.path.realpath(path), [])
        self._port = port

    def _busy_message(self, path: str) -> str:
        holder = describe_holders(port_holders(path))
        return (
            f"port {self.port_url} is busy (opened exclusively by {holder}): "
            "stop that program, or give this device another port"
        )

    def _lost(self, exc: BaseException) -> LinkClosed:
        """The port failed under us; note whether its device node went with it."""
        if self._local and (not os.path.exists(self.port_url) or self.port_url.startswith("/dev/pts/")):
            self._vanished = True
        return LinkClosed(f"{self.port_url}: {exc}")

    def close(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            # Closing a port whose device is gone can fail; it is closed either way.
            with contextlib.suppress(serial.SerialException, OSError, ValueError):
                if self._local and port.fd is not None:
                    fcntl.ioctl(port.fd, termios.TIOCNXCL)  # a pty keeps the flag after its last close
                port.close()

    def _require(self) -> serial.Serial:
        if self._port is None:
            raise LinkError(f"{self.port_url} is not open")
        return self._port

    def read(self, timeout_s: float) -> bytes:
        port = self._require()
        abort = getattr(port, "pipe_abort_read_r", None)
        if type(port) is serial.Serial and port.fd is not None and abort is not None:  # a device node, not spy://
            return self._read_descriptor(port.fd, abort, timeout_s)
        try:
            if port.timeout != timeout_s:
                port.timeout = timeout_s  # pyserial re-applies every termios setting on each change
            first: bytes = port.read(1)
            if not first:
                return b""
            waiting = port.in_waiting
            return first + port.read(waiting) if waiting else first
        except (serial.SerialException, OSError) as exc:
            raise self._lost(exc) from exc

    def _read_descriptor(self, descriptor: int, abort: int, timeout_s: float) -> bytes:
        """A POSIX port's read on the frame path: one wait and one read of all that arrived.

        pyserial's own ``read(1)`` then ``read(in_waiting)`` costs four system calls and its
        timeout bookkeeping per record, on the reader thread for every record a unit sends. This
        waits on the same descriptors pyserial does (its abort pipe is what ``cancel`` writes)."""
        try:
            ready, _, _ = select.select([descriptor, abort], [], [], timeout_s)
        except (OSError, ValueError) as exc:  # ValueError: the port was closed under us (-1)
            raise self._lost(exc) from exc
        if abort in ready:
            os.read(abort, 1000)
            return b""
        return self._read_now(descriptor) if ready else b""

    def descriptor(self) -> int | None:
        """The open port's descriptor, for a selector shared by every streaming port; None for
        pyserial's URL handlers (``loop://``, ``spy://``...), which are read through ``read``."""
        port = self._port
        if port is None or type(port) is not serial.Serial or port.fd is None:
            return None
        descriptor: int = port.fd
        return descriptor

    def read_ready(self) -> bytes:
        """What has arrived, without waiting: one ``read`` for a selector that found the port
        readable."""
        descriptor = self.descriptor()
        if descriptor is None:
            raise LinkError(f"{self.port_url} is not open")
        return self._read_now(descriptor)

    def _read_now(self, descriptor: int) -> bytes:
        try:
            data = os.read(descriptor, READ_SIZE)
        except BlockingIOError:
            return b""
        except (OSError, ValueError) as exc:
            raise self._lost(exc) from exc
        if not data:
            # A disconnected device is always ready to read but returns nothing (as pyserial says).
            raise self._lost(OSError("device reports readiness to read but returned no data"))
        return data

    def write(self, data: bytes) -> None:
        port = self._require()
        try:
            port.write(data)
        except (serial.SerialException, OSError) as exc:
            raise self._lost(exc) from exc

    def discard_input(self) -> None:
        port = self._require()
        try:
            port.reset_input_buffer()
        except (serial.SerialException, OSError) as exc:
            raise self._lost(exc) from exc

    def cancel(self) -> None:
        port = self._port
        if port is not None and hasattr(port, "cancel_read"):
            try:
                port.cancel_read()
            except OSError:  # the reader closed the port meanwhile: nothing is left to wake
                return


def open_serial_url(url: str, defaults: SerialSettings) -> SerialLink:
    return SerialLink.from_url(url, defaults)

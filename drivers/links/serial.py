"""The serial link on pyserial: a real port, a pty, or pyserial's loop/socket/spy URLs; no protocol.

pyserial's exceptions are translated into ``LinkError``/``LinkClosed`` here and nowhere else.
"""

from __future__ import annotations

import contextlib

import serial

from capd.drivers.links import query_params
from capd.drivers.wire import SerialSettings
from capd.errors import ConfigError, LinkClosed, LinkError, Problem

_PARITY = {"N": serial.PARITY_NONE, "E": serial.PARITY_EVEN, "O": serial.PARITY_ODD}
_QUERY_KEYS = {"baud", "bytesize", "parity", "stopbits", "rtscts"}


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


class SerialLink:
    """A pyserial port opened from a URL with the family's default line settings."""

    def __init__(self, port_url: str, settings: SerialSettings) -> None:
        self.port_url = port_url
        self.settings = settings
        self.description = f"{port_url} at {settings.baud} baud"
        self._port: serial.Serial | None = None

    @classmethod
    def from_url(cls, url: str, defaults: SerialSettings) -> SerialLink:
        settings = _settings_from_query(url, defaults)
        base = url.split("?", 1)[0]
        port_url = base.removeprefix("serial://") if base.startswith("serial://") else base
        return cls(port_url, settings)

    def open(self) -> None:
        if self._port is not None:
            return
        try:
            port = serial.serial_for_url(self.port_url, do_not_open=True)
            port.baudrate = self.settings.baud
            port.bytesize = self.settings.bytesize
            port.parity = _PARITY[self.settings.parity]
            port.stopbits = self.settings.stopbits
            port.rtscts = self.settings.rtscts
            port.timeout = 0
            port.open()
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"cannot open {self.port_url}: {exc}") from exc
        self._port = port

    def close(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            # Closing a port whose device is gone can fail; it is closed either way.
            with contextlib.suppress(serial.SerialException, OSError):
                port.close()

    def _require(self) -> serial.Serial:
        if self._port is None:
            raise LinkError(f"{self.port_url} is not open")
        return self._port

    def read(self, timeout_s: float) -> bytes:
        port = self._require()
        try:
            if port.timeout != timeout_s:
                port.timeout = timeout_s  # pyserial re-applies every termios setting on each change
            first: bytes = port.read(1)
            if not first:
                return b""
            waiting = port.in_waiting
            return first + port.read(waiting) if waiting else first
        except serial.SerialException as exc:
            raise LinkClosed(f"{self.port_url}: {exc}") from exc
        except OSError as exc:
            raise LinkClosed(f"{self.port_url}: {exc}") from exc

    def write(self, data: bytes) -> None:
        port = self._require()
        try:
            port.write(data)
        except (serial.SerialException, OSError) as exc:
            raise LinkClosed(f"{self.port_url}: {exc}") from exc

    def discard_input(self) -> None:
        port = self._require()
        try:
            port.reset_input_buffer()
        except (serial.SerialException, OSError) as exc:
            raise LinkClosed(f"{self.port_url}: {exc}") from exc

    def cancel(self) -> None:
        port = self._port
        if port is not None and hasattr(port, "cancel_read"):
            port.cancel_read()


def open_serial_url(url: str, defaults: SerialSettings) -> SerialLink:
    return SerialLink.from_url(url, defaults)

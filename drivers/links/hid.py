"""The HID link on hidapi (``hid://VID:PID[/serial]``): one input report per read; no device protocol.

hidapi's device object is made by an injectable factory: the real ``hid.device`` by default, or
one registered by name with ``register_backend`` and named in the URL (``?backend=NAME``), which
is how tests and simulators put ``capd.simulators.fakehid`` where the operating system's HID
stack would be. hidapi's exceptions (``OSError``, ``ValueError``) become ``LinkError`` /
``LinkClosed`` here and nowhere else.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable
from typing import Any, Protocol

from capd.drivers.links import device_ids, query_params
from capd.drivers.links.sliced import read_in_slices
from capd.drivers.wire import SerialSettings
from capd.errors import ConfigError, LinkClosed, LinkError, Problem

_QUERY_KEYS = {"backend", "report_size"}
REPORT_SIZE = 64  # the largest input report read at once (the Wii Remote's are 22 bytes)


class HidDevice(Protocol):
    """The part of ``hid.device`` capd uses."""

    def open(self, vendor_id: int = 0, product_id: int = 0, serial_number: str | None = None) -> None: ...

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]: ...

    def write(self, buff: bytes) -> int: ...

    def close(self) -> None: ...


HidFactory = Callable[[], HidDevice]

HID_BACKENDS: dict[str, HidFactory] = {}
"""Named device factories that ``hid://…?backend=NAME`` URLs can select (tests, simulators)."""


def register_backend(name: str, factory: HidFactory) -> None:
    HID_BACKENDS[name] = factory


def unregister_backend(name: str) -> None:
    HID_BACKENDS.pop(name, None)


def _system_factory() -> HidDevice:
    import hid  # noqa: PLC0415 - the HID stack only when a real device is opened

    device: Any = hid.device()
    return device  # type: ignore[no-any-return]


class HidLink:
    """One HID device found by vendor, product and (optionally) serial number."""

    def __init__(
        self,
        vendor: int,
        product: int,
        serial: str | None = None,
        factory: HidFactory | None = None,
        report_size: int = REPORT_SIZE,
    ) -> None:
        self.vendor = vendor
        self.product = product
        self.serial = serial
        self.factory = factory or _system_factory
        self.report_size = report_size
        where = f"/{serial}" if serial else ""
        self.description = f"hid://{vendor:04x}:{product:04x}{where}"
        self._device: HidDevice | None = None
        self._cancelled = threading.Event()

    def open(self) -> None:
        if self._device is not None:
            return
        device = self.factory()
        try:
            device.open(self.vendor, self.product, self.serial)
        except (OSError, ValueError) as exc:
            raise LinkError(f"cannot open {self.description}: {exc} (connected, paired, permitted?)") from exc
        self._cancelled.clear()
        self._device = device

    def close(self) -> None:
        device, self._device = self._device, None
        if device is not None:
            # A device that went away cannot be closed cleanly; it is closed either way.
            with contextlib.suppress(OSError, ValueError):
                device.close()

    def _require(self) -> HidDevice:
        if self._device is None:
            raise LinkError(f"{self.description} is not open")
        return self._device

    def _gone(self, exc: Exception) -> LinkClosed:
        self.close()
        return LinkClosed(f"{self.description}: device gone ({exc})")

    def read(self, timeout_s: float) -> bytes:
        device = self._require()

        def read_slice(timeout_ms: int) -> bytes:
            try:
                return bytes(device.read(self.report_size, timeout_ms))
            except (OSError, ValueError) as exc:
                raise self._gone(exc) from exc

        return read_in_slices(read_slice, timeout_s, self._cancelled)

    def write(self, data: bytes) -> None:
        device = self._require()
        try:
            written = device.write(data)
        except (OSError, ValueError) as exc:
            raise self._gone(exc) from exc
        if written < 0:
            raise self._gone(OSError("write failed"))

    def discard_input(self) -> None:
        device = self._require()
        for _ in range(256):  # bounded: a device reporting faster than we drain cannot hold us
            try:
                if not device.read(self.report_size, 1):
                    return
            except (OSError, ValueError) as exc:
                raise self._gone(exc) from exc

    def cancel(self) -> None:
        self._cancelled.set()


def open_hid_url(url: str, defaults: SerialSettings | None = None) -> HidLink:
    """An unopened link for ``hid://VID:PID[/serial][?backend=NAME]`` (VID and PID in hex;
    ``defaults``, a serial line's settings, mean nothing on HID)."""
    problems: list[Problem] = []
    vendor, product, serial = device_ids(url, problems)
    params = query_params(url)
    problems += [Problem(k, "unknown hid parameter") for k in params if k not in _QUERY_KEYS]
    factory: HidFactory | None = None
    if "backend" in params:
        factory = HID_BACKENDS.get(params["backend"])
        if factory is None:
            problems.append(Problem("backend", f"no HID backend registered as {params['backend']!r}"))
    report_size = REPORT_SIZE
    if "report_size" in params:
        try:
            report_size = int(params["report_size"])
        except ValueError:
            problems.append(Problem("report_size", f"expected an integer, got {params['report_size']!r}"))
    if problems:
        raise ConfigError(url, problems)
    return HidLink(vendor, product, serial, factory, report_size)

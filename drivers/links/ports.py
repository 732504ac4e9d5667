"""What is plugged in: serial ports (with their stable by-id names), USB and HID trackers; no I/O to them.

``capd devices`` lists these. Serial ports come from pyserial's ``list_ports`` and are matched
with the udev symlinks in ``/dev/serial/by-id`` (names that survive re-plugging, unlike
``/dev/ttyUSB0``); USB devices come from pyusb and HID devices from hidapi, filtered by the
vendor IDs the caller gives (the families' records). A missing library or backend gives an empty list, never
an error: a listing is best-effort.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from capd.drivers.links.serial import BY_ID, by_id_names
from capd.drivers.links.usb import UsbDeviceInfo, list_usb_devices


@dataclass(frozen=True, slots=True)
class SerialPortInfo:
    """One serial port: its device node, its by-id names, and what the USB adapter says."""

    device: str
    by_id: tuple[str, ...] = ()
    description: str = ""
    vendor: int | None = None
    product: int | None = None
    serial: str | None = None


@dataclass(frozen=True, slots=True)
class HidDeviceInfo:
    vendor: int
    product: int
    path: str
    serial: str | None = None
    product_name: str | None = None


@dataclass(frozen=True)
class Inventory:
    serial_ports: list[SerialPortInfo] = field(default_factory=list)
    usb: list[UsbDeviceInfo] = field(default_factory=list)
    hid: list[HidDeviceInfo] = field(default_factory=list)


def list_serial_ports(directory: Path = BY_ID) -> list[SerialPortInfo]:
    from serial.tools import list_ports  # noqa: PLC0415 - pyserial only when listing

    stable = by_id_names(directory)
    ports = []
    for port in sorted(list_ports.comports(), key=lambda p: p.device):
        ports.append(
            SerialPortInfo(
                device=port.device,
                by_id=tuple(stable.get(os.path.realpath(port.device), ())),
                description=port.description if port.description != "n/a" else "",
                vendor=port.vid,
                product=port.pid,
                serial=port.serial_number,
            )
        )
    return ports


def list_hid_devices(
    vendors: set[int], enumerate_hid: Callable[[], list[dict[str, Any]]] | None = None
) -> list[HidDeviceInfo]:
    """HID devices of ``vendors``; [] when hidapi is missing or cannot enumerate."""
    if enumerate_hid is None:
        try:
            import hid  # noqa: PLC0415 - hidapi only when listing

            enumerate_hid = hid.enumerate
        except ImportError:
            return []
    try:
        found = enumerate_hid()
    except OSError:
        return []
    return [
        HidDeviceInfo(
            vendor=int(d["vendor_id"]),
            product=int(d["product_id"]),
            path=d["path"].decode(errors="replace") if isinstance(d["path"], bytes) else str(d["path"]),
            serial=d.get("serial_number") or None,
            product_name=d.get("product_string") or None,
        )
        for d in found
        if int(d["vendor_id"]) in vendors
    ]


def inventory(vendors: set[int], usb_backend: Any = None, directory: Path = BY_ID) -> Inventory:
    """Everything ``capd devices`` lists: every serial port, and USB and HID devices of ``vendors``."""
    return Inventory(list_serial_ports(directory), list_usb_devices(vendors, usb_backend), list_hid_devices(vendors))

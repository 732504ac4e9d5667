"""``capd devices``: list ports and USB/HID trackers, ``--probe PORT`` asks who answers; configures nothing.

The listing only reads what the system says (pyserial's port list with the stable
``/dev/serial/by-id`` names, pyusb and hidapi filtered by the vendor IDs in the families'
records). A probe opens the port at each usual baud rate in turn and runs every family's probe
(its record's question that changes nothing on the unit), lowest ``probe_rank`` first: the Flock's
EXAMINE VALUE, the FASTRAK's and Isotrak's ``S`` status, the Liberty's WhoAmI. A streaming Flock
cannot be asked anything without stopping it, so a probe that hears bytes but no answer says so.
``--udev-rules`` prints the udev rules for every family's USB/HID identities (the shipped
``systemd/60-capd-trackers.rules`` is this output).
"""

from __future__ import annotations

import argparse
from typing import Any

from capd.drivers import all_families
from capd.drivers.lifecycle import Family, UsbId
from capd.drivers.links import open_link
from capd.drivers.links.ports import inventory
from capd.drivers.probing import ProbeResult, listen
from capd.errors import LinkError, UsageError
from capd.realtime import WAKE_LATENCY_DEVICE

BAUDS = (115200, 57600, 38400, 19200, 9600)
# USB-serial adapters serial trackers sit behind (FTDI, Prolific, Silicon Labs, WCH).
SERIAL_ADAPTER_VENDORS = (0x0403, 0x067B, 0x10C4, 0x1A86)


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("devices", help="list serial ports and USB/HID trackers, or probe a port")
    parser.add_argument("--probe", metavar="PORT", help="ask PORT which tracker answers (e.g. /dev/ttyUSB0)")
    parser.add_argument("--baud", type=int, action="append", help="probe only at this rate (repeatable)")
    parser.add_argument("--timeout", type=float, default=0.3, help="seconds to wait for each answer")
    parser.add_argument("--udev-rules", action="store_true", help="print udev rules for every tracker capd drives")
    parser.set_defaults(func=run)


def usb_ids(families: list[Family] | None = None) -> dict[tuple[int, int], UsbId]:
    """Every USB/HID identity the families' records list."""
    return {(i.vendor, i.product): i for f in families or all_families() for i in f.usb_ids}


def probe(port: str, bauds: tuple[int, ...] = BAUDS, seconds: float = 0.3) -> tuple[ProbeResult | None, list[str]]:
    """The first family that answers on ``port``, and a note per rate where bytes came but no answer."""
    notes: list[str] = []
    probes = [f.probe for f in sorted(all_families(), key=lambda f: f.probe_rank) if f.probe is not None]
    for tried, baud in enumerate(bauds):
        link = open_link(f"serial://{port}?baud={baud}", where=port)
        try:
            link.open()
        except LinkError as exc:
            raise UsageError(f"capd devices --probe: {exc}") from None
        try:
            heard = listen(link, seconds)
            found = next((r for p in probes if (r := p(link, baud, seconds, tried > 0)) is not None), None)
            if found is not None:
                return found, notes
            if heard:
                notes.append(
                    f"{baud} baud: {len(heard)} bytes arrived unasked but nothing answered "
                    "(a Flock of Birds streaming, which capd will not stop, or another rate)"
                )
        except LinkError as exc:
            notes.append(f"{baud} baud: {exc}")
        finally:
            link.close()
    return None, notes


def _print_inventory() -> None:
    known = usb_ids()
    vendors = {vendor: i.vendor_name for (vendor, _), i in known.items()}
    found = inventory(set(vendors))
    print("serial ports:")
    for port in found.serial_ports:
        names = ", ".join(port.by_id) or "(no /dev/serial/by-id name)"
        usb = f" [{port.vendor:04x}:{port.product:04x}]" if port.vendor is not None and port.product is not None else ""
        print(f"  {port.device}{usb} {port.description}".rstrip())
        print(f"    {names}")
    if not found.serial_ports:
        print("  none")
    print("USB trackers:")
    for device in found.usb:
        identity = known.get((device.vendor, device.product))
        model = identity.model if identity else ""
        if identity and identity.needs_firmware:
            model = f"{model}, waiting for the vendor's firmware download"
        words = (vendors.get(device.vendor, ""), model or device.product_name or "", device.serial or "")
        name = ", ".join(x for x in words if x)
        print(f"  usb://{device.vendor:04X}:{device.product:04X} bus {device.bus} address {device.address}: {name}")
    if not found.usb:
        print("  none")
    print("HID trackers:")
    for hid in found.hid:
        identity = known.get((hid.vendor, hid.product))
        words = (
            vendors.get(hid.vendor, ""),
            (identity.model if identity else hid.product_name) or "",
            hid.serial or "",
        )
        name = ", ".join(x for x in words if x)
        print(f"  hid://{hid.vendor:04X}:{hid.product:04X} ({hid.path}): {name}")
    if not found.hid:
        print("  none")


def udev_rules(families: list[Family] | None = None) -> str:
    """udev rules giving the capd user's group the families' USB and HID devices and the CPUs'
    wake-up latency request (``[rig] realtime``), and keeping ModemManager off the USB-serial
    adapters serial trackers hang on."""
    families = families or all_families()
    lines = [
        "# udev rules for trackers capd drives (capd devices --udev-rules): group access for the capd user,",
        "# stable names, no ModemManager.",
    ]
    for family in families:
        usb = sorted({i.vendor for i in family.usb_ids if i.bus == "usb"})
        hid = sorted({i.product for i in family.usb_ids if i.bus == "hid"})
        if usb or hid:
            lines.append(f"# {family.name}: {family.description}")
        for vendor in usb:
            products = "|".join(f"{i.product:04x}" for i in family.usb_ids if i.vendor == vendor and i.bus == "usb")
            lines.append(
                f'SUBSYSTEM=="usb", ATTRS{{idVendor}}=="{vendor:04x}", ATTRS{{idProduct}}=="{products}", '
                'MODE="0660", GROUP="plugdev", TAG+="systemd"'
            )
        if hid:
            vendor = next(i.vendor for i in family.usb_ids if i.bus == "hid")
            products = "|".join(f"{p:04x}" for p in hid)
            lines.append(
                f'KERNEL=="hidraw*", ATTRS{{idVendor}}=="{vendor:04x}", ATTRS{{idProduct}}=="{products}", '
                'MODE="0660", GROUP="plugdev"'
            )
    adapters = "|".join(f"{v:04x}" for v in SERIAL_ADAPTER_VENDORS)
    lines.append("# Serial trackers behind USB-serial adapters: keep ModemManager from probing them.")
    lines.append(f'SUBSYSTEM=="tty", ENV{{ID_VENDOR_ID}}=="{adapters}", ENV{{ID_MM_DEVICE_IGNORE}}="1"')
    lines.append("# [rig] realtime: the capd user may hold the CPUs' wake-up latency at zero (capd.realtime).")
    lines.append(f'KERNEL=="{WAKE_LATENCY_DEVICE.removeprefix("/dev/")}", MODE="0660", GROUP="capd"')
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    if args.udev_rules:
        print(udev_rules(), end="")
        return 0
    if args.probe is None:
        _print_inventory()
        return 0
    bauds = tuple(args.baud) if args.baud else BAUDS
    found, notes = probe(args.probe, bauds, args.timeout)
    for note in notes:
        print(f"{args.probe}: {note}")
    if found is None:
        print(f"{args.probe}: no tracker answered at {', '.join(str(b) for b in bauds)} baud")
        return 1
    print(f"{args.probe}: {found.describe()}")
    print(f"  use: capd run --device {found.family}=serial://{args.probe}?baud={found.baud}")
    return 0

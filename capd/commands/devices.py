"""``capd devices``: list ports and USB/HID trackers, ``--probe PORT`` asks who answers; configures nothing.

The listing only reads what the system says (pyserial's port list with the stable
``/dev/serial/by-id`` names, pyusb and hidapi filtered by tracker vendor IDs). A probe opens
the port at each usual baud rate in turn and asks, with short timeouts, only questions that
change nothing on the unit: the Flock's EXAMINE VALUE (model ID, revision), the FASTRAK's and
Isotrak's ``S`` status, and the Liberty's WhoAmI (``^V``). The Flock question goes first,
because the Polhemus letters are commands to a Flock (``S`` would change its report rate) while
the Flock's bytes only earn an error reply from a Polhemus unit. A streaming Flock cannot be
asked anything without stopping it, so a probe that hears bytes but no answer says so.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any

from capd.clock import MonotonicClock
from capd.drivers.fastrak import protocol as ft
from capd.drivers.flock import protocol as fp
from capd.drivers.isotrak import protocol as ip
from capd.drivers.liberty import protocol as lp
from capd.drivers.links import Link, open_link
from capd.drivers.links.ports import TRACKER_VENDORS, inventory
from capd.errors import LinkError, UsageError

BAUDS = (115200, 57600, 38400, 19200, 9600)
FLOCK_MODEL = fp.encode_command(fp.examine(fp.P_MODEL_ID))
FLOCK_REVISION = fp.encode_command(fp.examine(fp.P_REVISION))
POLHEMUS_STATUS = b"\rS"  # CR first ends whatever an earlier question left half-typed
LIBERTY_WHOAMI = b"\r" + lp.encode_command(lp.Command(lp.WHOAMI))
LIBERTY_WORDS = {"liberty": "liberty", "patriot": "patriot", "latus": "latus"}


@dataclass(frozen=True)
class ProbeResult:
    """Which family answered on a port, at which rate, and what it says it is."""

    family: str
    baud: int
    model: str = ""

    def describe(self) -> str:
        model = f": {self.model}" if self.model else ""
        return f"{self.family} at {self.baud} baud{model}"


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("devices", help="list serial ports and USB/HID trackers, or probe a port")
    parser.add_argument("--probe", metavar="PORT", help="ask PORT which tracker answers (e.g. /dev/ttyUSB0)")
    parser.add_argument("--baud", type=int, action="append", help="probe only at this rate (repeatable)")
    parser.add_argument("--timeout", type=float, default=0.3, help="seconds to wait for each answer")
    parser.set_defaults(func=run)


def _listen(link: Link, seconds: float) -> bytes:
    clock = MonotonicClock()
    deadline = clock.now_ns() + round(seconds * 1e9)
    data = bytearray()
    while (remaining := (deadline - clock.now_ns()) / 1e9) > 0:
        data += link.read(min(remaining, 0.05))
    return bytes(data)


def _ask(link: Link, question: bytes, seconds: float) -> bytes:
    link.discard_input()
    link.write(question)
    return _listen(link, seconds)


def _flock(link: Link, baud: int, seconds: float, attempts: int) -> ProbeResult | None:
    # Asked twice after other rates: their line noise may have left the Flock holding half a
    # command (an FBB address prefix, say), which the first question then completes.
    for _ in range(attempts):
        answer = _ask(link, FLOCK_MODEL, seconds)
        if len(answer) == fp.EXAMINE_LENGTHS[fp.P_MODEL_ID] and all(0x20 <= b < 0x7F for b in answer):
            break
    else:
        return None
    revision = _ask(link, FLOCK_REVISION, seconds)
    model = answer.decode("ascii").strip()
    if len(revision) == 2:
        model += f", revision {revision[0]}.{revision[1]:02d}"
    return ProbeResult("flock", baud, model)


def _fastrak_or_isotrak(link: Link, baud: int, seconds: float) -> ProbeResult | None:
    answer = _ask(link, POLHEMUS_STATUS, seconds)
    for record in ft.RecordDecoder().feed(answer):
        if isinstance(record, ft.StatusRecord):
            return ProbeResult("fastrak", baud, f"{record.system_id.strip()}, version {record.version.strip()}")
    for other in ip.RecordDecoder().feed(answer):
        if isinstance(other, ip.StatusRecord):
            return ProbeResult("isotrak", baud, f"Isotrak II, version {other.version}")
    return None


def _liberty(link: Link, baud: int, seconds: float) -> ProbeResult | None:
    answer = _ask(link, LIBERTY_WHOAMI, seconds)
    for record in lp.RecordDecoder().feed(answer):
        if isinstance(record, lp.IdentityRecord):
            family = lp.MODEL_OF_PREAMBLE.get(record.preamble, "liberty")
            return ProbeResult(family, baud, f"{record.banner.strip()} ({record.max_sensors} sensors)")
    text = answer.decode("ascii", "replace")  # in ASCII mode (F0) WhoAmI is plain text
    for word, family in LIBERTY_WORDS.items():
        if word in text.lower():
            line = next(line for line in text.splitlines() if word in line.lower())
            return ProbeResult(family, baud, line.strip())
    return None


def probe(port: str, bauds: tuple[int, ...] = BAUDS, seconds: float = 0.3) -> tuple[ProbeResult | None, list[str]]:
    """The first family that answers on ``port``, and a note per rate where bytes came but no answer."""
    notes: list[str] = []
    for tried, baud in enumerate(bauds):
        link = open_link(f"serial://{port}?baud={baud}", where=port)
        try:
            link.open()
        except LinkError as exc:
            raise UsageError(f"capd devices --probe: {exc}") from None
        try:
            heard = _listen(link, seconds)
            found = (
                _flock(link, baud, seconds, 2 if tried else 1)
                or _fastrak_or_isotrak(link, baud, seconds)
                or _liberty(link, baud, seconds)
            )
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
    found = inventory()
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
        vendor = TRACKER_VENDORS.get(device.vendor, "")
        model = lp.USB_PRODUCTS.get(device.product, "") if device.vendor == lp.USB_VENDOR else ""
        if device.vendor == lp.USB_VENDOR and device.product in lp.USB_NEEDS_FIRMWARE:
            model = f"{lp.USB_NEEDS_FIRMWARE[device.product]}, waiting for the vendor's firmware download"
        name = ", ".join(x for x in (vendor, model or device.product_name or "", device.serial or "") if x)
        print(f"  usb://{device.vendor:04X}:{device.product:04X} bus {device.bus} address {device.address}: {name}")
    if not found.usb:
        print("  none")
    print("HID trackers:")
    for hid in found.hid:
        vendor = TRACKER_VENDORS.get(hid.vendor, "")
        name = ", ".join(x for x in (vendor, hid.product_name or "", hid.serial or "") if x)
        print(f"  hid://{hid.vendor:04X}:{hid.product:04X} ({hid.path}): {name}")
    if not found.hid:
        print("  none")


def run(args: argparse.Namespace) -> int:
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

"""Links: where a driver's bytes come from and go to, chosen by URL; no protocol knowledge here.

``open_link(url, defaults)`` returns an unopened ``Link``. Schemes: ``serial://PATH?baud=…``
(pyserial, whose own ``loop://``, ``socket://`` and ``spy://`` URLs pass straight through),
``usb://VID:PID`` (pyusb bulk endpoints), ``hid://VID:PID`` (hidapi) and ``lsl://…`` (an LSL
stream, ``drivers/lsl/link.py``). Only the modules of this package import pyserial, pyusb or
hidapi, and they translate those libraries' exceptions into ``capd.errors.LinkError`` once.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol
from urllib.parse import parse_qs, urlsplit

from capd.errors import ConfigError, Problem


class Link(Protocol):
    """A byte (or packet) channel to one device, opened and closed by its driver."""

    description: str  # for messages: "/dev/pts/5 at 115200 baud"

    def open(self) -> None:
        """Open the port; raise ``LinkError`` when it cannot be opened."""
        ...

    def close(self) -> None:
        """Close the port; safe to call twice or when never opened."""
        ...

    def read(self, timeout_s: float) -> bytes:
        """Wait up to ``timeout_s`` for input and return what is there (a whole packet on packet
        links); ``b""`` on timeout. Raise ``LinkClosed`` when the other end went away."""
        ...

    def write(self, data: bytes) -> None:
        """Send ``data``; raise ``LinkError`` on failure."""
        ...

    def discard_input(self) -> None:
        """Drop whatever input is waiting."""
        ...

    def cancel(self) -> None:
        """Wake a blocked ``read`` from another thread (it returns ``b""``)."""
        ...


@dataclass(frozen=True, slots=True)
class SerialSettings:
    """Serial line settings; a family's defaults are its unit's factory settings."""

    baud: int = 115200
    bytesize: Literal[7, 8] = 8
    parity: Literal["N", "E", "O"] = "N"
    stopbits: Literal[1, 2] = 1
    rtscts: bool = False


LinkFactory = Callable[[str, SerialSettings], Link]


def _open_serial(url: str, defaults: SerialSettings) -> Link:
    from capd.drivers.links.serial import SerialLink  # noqa: PLC0415 - pyserial only when used

    return SerialLink.from_url(url, defaults)


def _open_usb(url: str, defaults: SerialSettings) -> Link:
    from capd.drivers.links.usb import open_usb_url  # noqa: PLC0415 - pyusb only when used

    return open_usb_url(url)


def _open_hid(url: str, defaults: SerialSettings) -> Link:
    from capd.drivers.links.hid import open_hid_url  # noqa: PLC0415 - hidapi only when used

    return open_hid_url(url)


def _open_replay(url: str, defaults: SerialSettings) -> Link:
    from capd.drivers.links.replay import open_replay  # noqa: PLC0415 - the take reader only when used

    return open_replay(url, defaults)


def _open_lsl(url: str, defaults: SerialSettings) -> Link:
    from capd.drivers.lsl.link import open_lsl  # noqa: PLC0415 - pylsl only when used

    return open_lsl(url, defaults)


SCHEMES: dict[str, LinkFactory] = {
    "serial": _open_serial,
    "loop": _open_serial,
    "socket": _open_serial,
    "spy": _open_serial,
    "usb": _open_usb,
    "hid": _open_hid,
    "replay": _open_replay,
    "lsl": _open_lsl,
}


def open_link(url: str, defaults: SerialSettings | None = None, where: str = "link") -> Link:
    """An unopened link for ``url``; a ``ConfigError`` naming ``where`` if the URL is wrong."""
    scheme = urlsplit(url).scheme
    factory = SCHEMES.get(scheme)
    if factory is None:
        known = ", ".join(f"{s}://" for s in SCHEMES)
        raise ConfigError(where, [Problem("", f"unknown link scheme in {url!r} (known: {known}, sim://)")])
    return factory(url, defaults or SerialSettings())


def query_params(url: str) -> dict[str, str]:
    """The ``?key=value`` parameters of a link URL (last value wins)."""
    return {k: v[-1] for k, v in parse_qs(urlsplit(url).query).items()}


def device_ids(url: str, problems: list[Problem]) -> tuple[int, int, str | None]:
    """Vendor and product id (hexadecimal) and serial number of a ``SCHEME://VID:PID[/serial]`` URL;
    what is wrong with them goes into ``problems`` (the ids are then 0)."""
    parts = urlsplit(url)
    ids = parts.netloc.split(":")
    if len(ids) != 2:
        problems.append(Problem("", f"expected {parts.scheme}://VID:PID in {url!r}"))
        return 0, 0, None
    try:
        vendor, product = int(ids[0], 16), int(ids[1], 16)
    except ValueError:
        problems.append(Problem("", f"VID and PID must be hexadecimal in {url!r}"))
        return 0, 0, None
    return vendor, product, parts.path.strip("/") or None

"""Links: where a driver's bytes come from and go to, chosen by URL; no protocol knowledge here.

``open_link(url, defaults)`` returns an unopened ``Link``. Schemes: ``serial://PATH?baud=…``
(pyserial, whose own ``loop://``, ``socket://`` and ``spy://`` URLs pass straight through),
``usb://VID:PID`` (pyusb bulk endpoints), ``hid://VID:PID`` (hidapi) and ``lsl://…`` (an LSL
stream, ``drivers/lsl/link.py``). Only the modules of this package import pyserial, pyusb or
hidapi, and they translate those libraries' exceptions into ``capd.errors.LinkError`` once.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Protocol, runtime_checkable
from urllib.parse import parse_qs, urlsplit

from capd.drivers.wire import SerialSettings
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


@runtime_checkable
class SelectableLink(Link, Protocol):
    """A link whose input a selector can wait on (a POSIX serial port), so that one reader thread
    serves every streaming device instead of a thread each (``capd.drivers.streams``)."""

    def descriptor(self) -> int | None:
        """The descriptor to wait on while the link is open; None when it cannot be (not open, or
        a kind of port only ``read`` serves)."""
        ...

    def read_ready(self) -> bytes:
        """What has arrived, without waiting (a selector found the descriptor readable); raise
        ``LinkClosed`` when the other end went away."""
        ...


LinkFactory = Callable[[str, SerialSettings], Link]

# Scheme -> "module:factory", imported only when a URL names it: a link's library (pyserial,
# pyusb, hidapi) loads only when used, and the replay link, which reads takes, lives beside the
# take reader (capd.takes) without the drivers' wing importing it.
SCHEMES: dict[str, str] = {
    "serial": "capd.drivers.links.serial:open_serial_url",
    "loop": "capd.drivers.links.serial:open_serial_url",
    "socket": "capd.drivers.links.serial:open_serial_url",
    "spy": "capd.drivers.links.serial:open_serial_url",
    "usb": "capd.drivers.links.usb:open_usb_url",
    "hid": "capd.drivers.links.hid:open_hid_url",
    "replay": "capd.takes.replay_link:open_replay",
    "lsl": "capd.drivers.lsl.link:open_lsl",
}


def _factory(spec: str) -> LinkFactory:
    module, name = spec.split(":")
    factory: LinkFactory = getattr(importlib.import_module(module), name)
    return factory


def open_link(url: str, defaults: SerialSettings | None = None, where: str = "link") -> Link:
    """An unopened link for ``url``; a ``ConfigError`` naming ``where`` if the URL is wrong."""
    scheme = urlsplit(url).scheme
    spec = SCHEMES.get(scheme)
    if spec is None:
        known = ", ".join(f"{s}://" for s in SCHEMES)
        raise ConfigError(where, [Problem("", f"unknown link scheme in {url!r} (known: {known}, sim://)")])
    return _factory(spec)(url, defaults or SerialSettings())


def link_problems(url: str, defaults: SerialSettings | None = None) -> list[Problem]:
    """What is wrong with a link URL (scheme, path, query keys and numbers), found without opening
    anything, for ``capd check``; ``sim://`` URLs are the simulators' to check."""
    parts = urlsplit(url)
    if parts.scheme not in SCHEMES:
        known = ", ".join(f"{s}://" for s in (*SCHEMES, "sim"))
        return [Problem("", f"unknown link scheme {parts.scheme!r} in {url!r} (known: {known})")]
    if parts.scheme == "serial" and not (parts.netloc + parts.path).strip("/"):
        return [Problem("", f"no port path in {url!r} (serial:///dev/ttyUSB0, serial:///dev/serial/by-id/...)")]
    if parts.scheme == "replay":
        return []  # names a take, read when the replay starts
    try:
        open_link(url, defaults)
    except ConfigError as error:
        return list(error.problems)
    return []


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

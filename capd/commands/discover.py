"""``capd discover``: list the capd streams announced over mDNS (``_osc._udp`` with capd's TXT keys); no daemon.

Prints one line per stream: its schema and version, rig, rate, the announced address and port
(the sending host's interface and the stream's first destination port) and the service name;
``--json`` prints the same as a JSON list. Waits ``--timeout`` seconds for answers.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import socket
import sys
import threading
from typing import Any

from capd.discovery import browse
from capd.errors import UsageError


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("discover", help="list the capd streams on the network (mDNS)")
    parser.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for answers (default 3)")
    parser.add_argument(
        "--interface",
        action="append",
        default=[],
        metavar="IP",
        help="browse through this local address only (repeatable; default: every interface)",
    )
    parser.add_argument("--json", action="store_true", help="print a JSON list instead of lines")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.timeout <= 0:
        raise UsageError(f"--timeout must be more than 0, got {args.timeout}")
    problems = [problem for address in args.interface if (problem := _not_local(address)) is not None]
    if problems:
        raise UsageError("; ".join(problems))
    try:
        streams = browse(threading.Event(), args.timeout, args.interface)
    except OSError as error:  # no multicast route, an interface gone while browsing
        print(f"capd: cannot browse mDNS: {error.strerror or error}", file=sys.stderr)
        return 1
    if args.json:
        print(
            json.dumps(
                [{"name": s.name, "addresses": list(s.addresses), "port": s.port, **s.properties} for s in streams],
                indent=2,
            )
        )
        return 0
    if not streams:
        print(f"capd: no capd streams announced within {args.timeout:g} s", file=sys.stderr)
        return 0
    for stream in sorted(streams, key=lambda s: s.name):
        p = stream.properties
        where = ", ".join(f"{a}:{stream.port}" for a in stream.addresses)
        print(
            f"{p.get('schema')} v{p.get('schemavers')}  rig {p.get('rig')}  {p.get('rate')} Hz  at {where}  "
            f"({stream.name.removesuffix('._osc._udp.local.')})"
        )
    return 0


def _not_local(address: str) -> str | None:
    """What is wrong with ``--interface address``: not an IP address, or not one of this machine's.

    Found by binding a socket to it, which sends nothing: no packet leaves for an address that is
    not ours."""
    try:
        version = ipaddress.ip_address(address).version
    except ValueError:
        return f"--interface {address!r}: not an IP address"
    with socket.socket(socket.AF_INET6 if version == 6 else socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.bind((address, 0))
        except OSError:
            return f"--interface {address}: not an address of this machine (ip address lists them)"
    return None

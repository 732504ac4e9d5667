"""``capd sim FAMILY``: serve a simulated unit on a pseudo-terminal until stopped; no driver.

The first line of standard output is the device path to open (``--link PATH`` makes it a
stable symlink), then the simulator serves until Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from capd.clock import MonotonicClock
from capd.drivers import FAMILIES
from capd.errors import UsageError
from capd.simulators import starter


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("sim", help="serve a simulated tracker on a pseudo-terminal")
    parser.add_argument("family", help=f"the unit to simulate: {', '.join(sorted(FAMILIES))}")
    parser.add_argument("--stations", "--sensors", type=int, dest="stations", help="stations/sensors/birds")
    parser.add_argument("--baud", type=int, help="the unit's baud rate (default: its factory setting)")
    parser.add_argument("--rate", type=float, help="records (or cycles) per second, for load tests")
    parser.add_argument(
        "--simultaneous",
        action="store_true",
        help="every station in every cycle (a load test, faster than the real unit)",
    )
    parser.add_argument(
        "--fault",
        action="append",
        default=[],
        help="misbehave: KIND[@SECONDS][:ARG[:DURATION]], KIND one of garbage, torn, reset, "
        "unplug, silent, baud (repeatable; see capd/simulators/faults.py)",
    )
    parser.add_argument("--link", type=Path, help="also keep a symlink to the pty at this path")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    start = starter(args.family)
    if start is None:
        raise UsageError(f"no simulator for {args.family!r} (device families: {', '.join(sorted(FAMILIES))})")
    params = {
        "stations": args.stations,
        "sensors": args.stations,
        "baud": args.baud,
        "rate": args.rate,
        "simultaneous": "1" if args.simultaneous else None,
        "fault": ",".join(args.fault) or None,
        "link": str(args.link) if args.link else None,
    }
    try:
        device = start({k: str(v) for k, v in params.items() if v is not None}, MonotonicClock())
    except ValueError as exc:
        raise UsageError(f"capd sim {args.family}: {exc}") from None
    stop = threading.Event()

    def request_stop(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, request_stop)
    signal.signal(signal.SIGINT, request_stop)
    print(device.path or device.link.description, flush=True)
    try:
        if device.serve is not None:
            device.serve(stop)
        else:
            stop.wait()
    finally:
        device.close()
    print("capd sim: stopped", file=sys.stderr)
    return 0

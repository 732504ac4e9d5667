"""``capd run``: the main job: a rig from a config (or the embedded default) until stopped.

With no ``--config`` it runs the embedded default (a simulated 4-station FASTRAK on a pty, read
by the real driver, OSC to 127.0.0.1:9000). Ctrl-C or SIGTERM stops it cleanly with status 0.
The live status is one redrawn line on a terminal, and a log line every ``[status]
interval_s`` otherwise.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from typing import Any

from capd import systemd
from capd.clock import MonotonicClock
from capd.config import Config, config_with_overrides, default_config_text, parse_toml, read_config_text
from capd.pipeline import Pipeline, status_line

log = logging.getLogger("capd.run")


def add_rig_arguments(parser: argparse.ArgumentParser) -> None:
    """The options that choose a rig, shared by the commands that run one."""
    parser.add_argument("-c", "--config", help="the TOML config file (default: the embedded simulated rig)")
    parser.add_argument("--device", action="append", default=[], metavar="FAMILY=URL",
                        help="a device, e.g. fastrak=serial:///dev/ttyUSB0?baud=115200 (repeatable)")
    parser.add_argument("--osc", action="append", default=[], metavar="HOST:PORT",
                        help="send capd-schema OSC here (repeatable; replaces the config's OSC outputs)")
    parser.add_argument("--vmc", action="append", default=[], metavar="HOST:PORT",
                        help="send VMC (Performer) here, e.g. 127.0.0.1:39539 (repeatable; replaces the config's)")
    parser.add_argument("--http", metavar="HOST:PORT",
                        help="where the HTTP control API listens (default 127.0.0.1:8740)")


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("run", help="run a rig: devices in, OSC (and takes) out")
    add_rig_arguments(parser)
    parser.add_argument("--takes", metavar="DIR",
                        help="the takes folder for recording (default $XDG_DATA_HOME/capd/takes)")
    parser.set_defaults(func=run)


def rig_config(args: argparse.Namespace) -> Config:
    """The config that ``--config``, ``--device`` and ``--osc`` describe together."""
    if args.config:
        text, source = read_config_text(args.config), args.config
    else:
        text, source = default_config_text(), "(embedded default)"
    # Commands that build their own Namespace (record, replay) need not carry --vmc and --http.
    vmc, http, takes = getattr(args, "vmc", []), getattr(args, "http", None), getattr(args, "takes", None)
    if args.device or args.osc or vmc or http or takes:
        source = f"{source} with command-line options" if args.config else "(command line)"
    return config_with_overrides(parse_toml(text, source), source, args.device, args.osc, vmc=vmc, http=http,
                                 takes=takes)


def install_stop_handlers(stop: threading.Event) -> None:
    def request_stop(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)


def report_until_stopped(pipeline: Pipeline, stop: threading.Event) -> None:
    """The live status: a redrawn line on a terminal, a log line now and then otherwise; and
    systemd's watchdog, petted from this loop so a wedged process gets restarted."""
    status_options = pipeline.config.section("status")
    on_terminal = sys.stdout.isatty()
    log_interval = status_options.refresh_s if on_terminal else status_options.interval_s
    watchdog = systemd.watchdog_interval_s()
    tick = min(log_interval, watchdog) if watchdog else log_interval
    next_line = time.monotonic() + log_interval
    while not stop.wait(tick):
        if watchdog:
            systemd.notify("WATCHDOG=1")
        if time.monotonic() < next_line:
            continue
        next_line += log_interval
        line = status_line(pipeline.status())
        systemd.notify(f"STATUS={line}")
        if on_terminal:
            sys.stdout.write("\r\x1b[2K" + line)
            sys.stdout.flush()
        else:
            log.warning("%s", line)
    if on_terminal:
        sys.stdout.write("\n")


def run(args: argparse.Namespace) -> int:
    config = rig_config(args)
    stop = threading.Event()
    install_stop_handlers(stop)
    pipeline = Pipeline(config, MonotonicClock())
    pipeline.start()
    systemd.notify("READY=1")
    try:
        report_until_stopped(pipeline, stop)
    finally:
        systemd.notify("STOPPING=1")
        pipeline.stop()
    print(f"capd: stopped after {pipeline.frames_out} frames", file=sys.stderr)
    return 0

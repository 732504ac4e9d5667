"""``capd takes list|info|verify|recover``: look after recorded takes; no recording or replay.

A take is named by its path, or by its name in the takes folder (``--takes DIR``, default
``$XDG_DATA_HOME/capd/takes``). ``verify`` reads every chunk and checks every CRC: exit 0 when
all is well (a never-closed take's torn last chunk is reported, as a crash leaves one), 1 when
damage was found in the middle, 2 when the file is not a take.
"""

from __future__ import annotations

import argparse
from datetime import datetime
from pathlib import Path
from typing import Any

from capd.errors import FormatError
from capd.takes.reader import Damage, ScanReport, TakeReader, recover
from capd.takes.writer import PART_SUFFIX, TAKE_SUFFIX, default_takes_folder


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("takes", help="list, inspect, verify and recover recorded takes")
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    listing = actions.add_parser("list", help="the takes in the takes folder")
    listing.add_argument("--takes", metavar="DIR", help=f"the takes folder (default {default_takes_folder()})")
    listing.set_defaults(func=run_list)
    for name, func, text in (
        ("info", run_info, "what a take holds: rig, devices, duration, frames"),
        ("verify", run_verify, "read every chunk of a take and report damage and gaps"),
        ("recover", run_recover, "make a closed take from one left as .part"),
    ):
        action = actions.add_parser(name, help=text)
        action.add_argument("take", help="a take's path, or its name in the takes folder")
        action.add_argument("--takes", metavar="DIR", help="the takes folder for names")
        action.set_defaults(func=func)


def _folder(args: argparse.Namespace) -> Path:
    return Path(args.takes).expanduser() if args.takes else default_takes_folder()


def resolve_take(name: str, folder: Path) -> Path:
    """``name`` as a path if it exists, else the take of that name in ``folder``: ``NAME``,
    ``NAME.take`` or ``NAME.take.part`` (so ``scene12``, ``scene12.take`` and the path all work)."""
    path = Path(name)
    if path.exists() or path.name != name:  # a path with folders names that file, nothing else
        return path
    for candidate in (name, f"{name}{TAKE_SUFFIX}", f"{name}{PART_SUFFIX}"):
        if (folder / candidate).exists():
            return folder / candidate
    raise FormatError(name, f"no such take here or in the takes folder {folder}")


def _state(reader: TakeReader) -> str:
    if not reader.closed:
        return "not closed (capd takes recover repairs it)"
    return "recovered" if reader.recovered else "closed"


def _started(reader: TakeReader) -> str:
    wall = reader.header.wall_start_ns
    return datetime.fromtimestamp(wall / 1e9).isoformat(sep=" ", timespec="seconds") if wall else "-"


def run_list(args: argparse.Namespace) -> int:
    folder = _folder(args)
    paths = sorted([*folder.glob(f"*{TAKE_SUFFIX}"), *folder.glob(f"*{PART_SUFFIX}")])
    if not paths:
        print(f"no takes in {folder}")
        return 0
    for path in paths:
        try:
            with TakeReader(path) as reader:
                devices = ",".join(str(d.get("name", "?")) for d in reader.header.devices) or "-"
                missing = reader.summary.get("missing_frames", 0)
                print(
                    f"{path.name}\t{_started(reader)}\t{reader.duration_s:.2f} s\t{reader.frame_count} frames"
                    f"\t{missing} missing\t{devices}\t{_state(reader)}"
                )
        except FormatError as error:
            print(f"{path.name}\tunreadable: {error.what}")
    return 0


def run_info(args: argparse.Namespace) -> int:
    path = resolve_take(args.take, _folder(args))
    with TakeReader(path) as reader:
        header = reader.header
        summary = reader.summary
        print(f"take:      {path}")
        print(f"state:     {_state(reader)}")
        print(f"rig:       {header.layout.name}, {len(header.layout)} channels: {', '.join(header.layout.names)}")
        for device in header.devices:
            settings = {k: v for k, v in device.items() if k != "name"}
            print(f"device:    {device.get('name', '?')} {settings if settings else ''}".rstrip())
        rate = f"{header.rate_hz:g} Hz" if header.rate_hz else "not stated"
        print(f"rate:      {rate}")
        print(f"started:   {_started(reader)}")
        print(f"duration:  {reader.duration_s:.3f} s")
        print(f"frames:    {reader.frame_count}")
        gaps = summary.get("gaps", [])
        missing = summary.get("missing_frames", 0)
        print(f"gaps:      {missing} frames missing in {len(gaps)} gaps" if gaps else "gaps:      none")
        for before, count in gaps[:10]:
            print(f"           {count} after seq {before}")
        print(f"raw bytes: {summary.get('raw_records', 0)} records")
        if header.skeleton is not None:
            print(f"skeleton:  {len(header.skeleton)} joints")
        if header.source:
            print(f"source:    {header.source.get('format', '?')} {header.source.get('file', '')}".rstrip())
        print(f"written by capd {header.capd_version}")
        for item in summary.get("damage", []):
            print(f"damage:    {Damage(**item).describe()}")
    return 0


def print_report(report: ScanReport, reader: TakeReader) -> None:
    duration = ((report.t_last_ns or 0) - (report.t_first_ns or 0)) / 1e9
    print(
        f"{reader.path}: {report.frames} frames, {duration:.3f} s, {report.raw_records} raw records, {_state(reader)}"
    )
    for before, missing in report.seq_gaps:
        print(f"  gap: {missing} frame(s) missing after seq {before}")
    for at_s, gap_s in report.time_gaps:
        print(f"  gap: {gap_s * 1e3:.1f} ms without frames at {at_s:.3f} s")
    for damage in report.damage:
        print(f"  damage: {damage.describe()}")


def _middle_damage(report: ScanReport) -> list[Damage]:
    return [d for d in report.damage if not d.reason.startswith("torn")]


def run_verify(args: argparse.Namespace) -> int:
    path = resolve_take(args.take, _folder(args))
    with TakeReader(path) as reader:
        report = reader.scan()
        if reader.closed and report.frames != reader.frame_count:
            print(f"  index says {reader.frame_count} frames, the chunks hold {report.frames}")
        print_report(report, reader)
        damaged = _middle_damage(report)
        print("verify: damaged" if damaged else "verify: ok")
        return 1 if damaged else 0


def run_recover(args: argparse.Namespace) -> int:
    path = resolve_take(args.take, _folder(args))
    target, report = recover(path)
    lost = sum(d.end - d.start for d in report.damage)
    print(
        f"recovered {target}: {report.frames} frames, {report.raw_records} raw records"
        + (f"; {lost} damaged bytes skipped" if lost else "")
    )
    return 0

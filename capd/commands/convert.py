"""``capd convert IN OUT``: between take, C3D, BVH, ASF/AMC (read) and CSV (write); no format code.

The formats come from the suffixes. An existing OUT is refused unless ``--force``. A progress
line shows on a terminal for large files. With ``--sdf NAME`` the motion is put onto that
skeleton first (``capd.solve.convert``): markers and sensors are solved, joints retargeted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from capd.commands.takes import resolve_take
from capd.formats.asf_amc import DEFAULT_RATE_HZ
from capd.formats.bvh import METRES_PER_UNIT
from capd.formats.convert import ConvertOptions, convert, file_format
from capd.solve.convert import convert_onto
from capd.takes.writer import default_takes_folder


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("convert", help="convert between take, C3D, BVH, ASF/AMC and CSV")
    parser.add_argument("input", help="a .take, .c3d, .bvh or .amc file")
    parser.add_argument("output", help="a .take, .c3d, .bvh or .csv file")
    parser.add_argument("--force", action="store_true", help="replace OUT if it exists")
    parser.add_argument("--order", help="BVH rotation channel order to write, e.g. ZXY (default: the source's)")
    parser.add_argument(
        "--bvh-units",
        choices=sorted(METRES_PER_UNIT),
        default="cm",
        help="the length unit of a BVH input (BVH does not say; default cm)",
    )
    parser.add_argument("--bvh-up", choices=("y", "z"), default="y", help="the up axis of a BVH input (default y)")
    parser.add_argument("--asf", help="the ASF skeleton of an AMC input (default: found beside it)")
    parser.add_argument(
        "--rate",
        type=float,
        default=DEFAULT_RATE_HZ,
        help=f"the frame rate of an AMC input (default {DEFAULT_RATE_HZ:g} Hz)",
    )
    parser.add_argument(
        "--sdf",
        nargs="?",
        const="",
        help="put the motion onto this skeleton (markers/sensors solved, joints retargeted); alone: the take's own",
    )
    parser.add_argument("--source", help="with --sdf: the SDF source the input's channels follow (default: its first)")
    parser.add_argument("--from-sdf", help="with --sdf: the SDF of the input's skeleton (default: found by its joints)")
    parser.add_argument("--takes", metavar="DIR", help="the takes folder, where a take input is found by name")
    parser.add_argument("--stream", metavar="NAME", help="the XDF input's stream to read (default: its MoCap streams)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    options = ConvertOptions(
        force=args.force,
        order=args.order,
        bvh_units=args.bvh_units,
        bvh_up=args.bvh_up,
        asf=args.asf,
        amc_rate_hz=args.rate,
        stream=args.stream,
    )
    source = args.input
    if "." not in Path(source).name or file_format(source) == "take":
        folder = Path(args.takes).expanduser() if args.takes else default_takes_folder()
        source = str(resolve_take(source, folder))
    if args.sdf is not None:
        done = convert_onto(
            source, args.output, options, args.sdf or None, source_name=args.source, from_sdf=args.from_sdf
        )
        print(f"wrote {args.output}: {len(done.data.frames)} frames, {done.how} onto {done.sdf}", file=sys.stderr)
        if done.report is not None:
            errors = done.report.errors_mm()
            worst = max(errors, key=lambda name: errors[name][1])
            mean = sum(m for m, _ in errors.values()) / len(errors)
            print(
                f"joint centres: mean {mean:.1f} mm over {len(errors)} joints; worst p95 {errors[worst][1]:.1f} mm"
                f" ({worst})",
                file=sys.stderr,
            )
        return 0
    warnings: list[str] = []
    header, frames = convert(source, args.output, options, warnings=warnings)
    for warning in warnings:
        print(f"warning: {args.input}: {warning}", file=sys.stderr)
    print(f"wrote {args.output}: {frames} frames, {len(header.layout)} channels", file=sys.stderr)
    return 0

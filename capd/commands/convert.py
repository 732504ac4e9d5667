"""``capd convert IN OUT``: between take, C3D, BVH, ASF/AMC (read) and CSV (write); no format code.

The formats come from the suffixes. An existing OUT is refused unless ``--force``. A progress
line shows on a terminal for large files.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from capd.formats.asf_amc import DEFAULT_RATE_HZ
from capd.formats.bvh import METRES_PER_UNIT
from capd.formats.convert import ConvertOptions, convert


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
    data = convert(args.input, args.output, options)
    print(f"wrote {args.output}: {data.frame_count} frames, {len(data.header.layout)} channels", file=sys.stderr)
    return 0

"""``capd plot IN --joints J,… -o OUT.png|OUT.svg``: curves of joint angles or markers; no plotting here.

A joint of the input's skeleton (or of ``--sdf``'s, for markers) plots its Euler angles; a
channel (a marker, a sensor) its x, y, z. The take's time markers are vertical lines and filled
samples orange dots (``capd.render.curves``).
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path
from typing import Any

from capd.errors import UsageError
from capd.files import write_atomically
from capd.formats.convert import ConvertOptions, load
from capd.skeleton import load_sdf


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("plot", help="plot joint angles or marker coordinates over time (PNG, SVG)")
    parser.add_argument("input", help="a .take, .c3d, .bvh or .amc file")
    parser.add_argument("--joints", required=True, help="comma-separated joints or channels, e.g. left_knee,LKNE")
    parser.add_argument("-o", "--output", required=True, help="OUT.png or OUT.svg")
    parser.add_argument("--sdf", help="the skeleton markers or sensors follow (to plot joint angles)")
    parser.add_argument("--source", help="with --sdf: the SDF source the input follows (default: its first)")
    parser.add_argument("--force", action="store_true", help="replace OUTPUT if it exists")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from capd.render.curves import plot_curves  # noqa: PLC0415 - matplotlib loads only for this command

    target = Path(args.output)
    kind = target.suffix.lower().lstrip(".")
    if kind not in ("png", "svg"):
        raise UsageError(f"{args.output}: expected .png or .svg")
    names = [n.strip() for n in args.joints.split(",") if n.strip()]
    if not names:
        raise UsageError("--joints: name at least one joint or channel")
    data = load(args.input, ConvertOptions())
    figure = plot_curves(data, names, load_sdf(args.sdf) if args.sdf else None, args.source)
    buffer = io.BytesIO()
    figure.savefig(buffer, format=kind)
    write_atomically(target, lambda handle: handle.write(buffer.getvalue()), args.force)
    print(f"{target}: {', '.join(names)} over {len(data.frames)} frames")
    return 0

"""``capd render IN -o OUT.mp4|OUT.gif|DIR/`` and ``capd render IN --pov DIR/``; no drawing here.

Any file capd reads (take, C3D, BVH, ASF/AMC): its markers, its skeleton (``--sdf`` gives markers
or sensors theirs), or both, from a camera at ``--azimuth``/``--elevation`` (degrees) framing the
whole motion, over a floor grid. ``OUT.gif`` is an animated GIF, ``OUT.mp4`` (or .mkv, .mov,
.webm, .avi) a video made by ffmpeg, a folder (``DIR/``) one PNG per frame; ``--pov DIR/``
writes one POV-Ray scene per frame instead. ``--every N`` draws every Nth frame (a GIF or video
defaults to at most 30 frames a second of the take).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from capd.errors import FormatError, UsageError
from capd.formats.convert import ConvertOptions, load
from capd.progress import ProgressBar
from capd.render.scene import Camera, scene_of
from capd.skeleton import load_sdf

_VIDEO = (".mp4", ".mkv", ".mov", ".webm", ".avi")


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("render", help="draw a motion frame by frame (GIF, video, PNGs, POV-Ray scenes)")
    parser.add_argument("input", help="a .take, .c3d, .bvh or .amc file")
    parser.add_argument("-o", "--output", help="OUT.gif, OUT.mp4 (ffmpeg) or DIR/ for PNG frames")
    parser.add_argument("--pov", help="DIR/: write one POV-Ray scene per frame there")
    parser.add_argument("--sdf", help="the skeleton markers or sensors follow (to draw their bones)")
    parser.add_argument("--source", help="with --sdf: the SDF source the input follows (default: its first)")
    parser.add_argument("--show", choices=("markers", "skeleton", "both"), default="both", help="what to draw")
    parser.add_argument("--azimuth", type=float, default=30.0, help="camera azimuth about Z, degrees from +X")
    parser.add_argument("--elevation", type=float, default=15.0, help="camera elevation above the floor, degrees")
    parser.add_argument("--size", default="640x480", help="image size WxH in pixels")
    parser.add_argument("--every", type=int, help="draw every Nth frame")
    parser.add_argument("--start", type=int, default=0, help="first frame (0-based)")
    parser.add_argument("--end", type=int, help="stop before this frame")
    parser.add_argument("--force", action="store_true", help="replace existing output files")
    parser.add_argument("--bvh-units", default="cm", help="the length unit of a BVH input (default cm)")
    parser.add_argument("--bvh-up", choices=("y", "z"), default="y", help="the up axis of a BVH input")
    parser.set_defaults(func=run)


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size {text!r}: expected WIDTHxHEIGHT, e.g. 640x480") from None
    if not (16 <= width <= 8192 and 16 <= height <= 8192):
        raise UsageError(f"--size {text!r}: each side must be 16 to 8192 pixels")
    return width, height


def run(args: argparse.Namespace) -> int:
    from capd.render import frames, povray  # noqa: PLC0415 - matplotlib loads only for this command

    if (args.output is None) == (args.pov is None):
        raise UsageError("give one of -o OUT (.gif, video or DIR/) or --pov DIR/")
    data = load(args.input, ConvertOptions(bvh_units=args.bvh_units, bvh_up=args.bvh_up))
    skeleton = load_sdf(args.sdf) if args.sdf else None
    scene = scene_of(data, skeleton, args.show, args.source)
    camera = Camera.framing(scene.all_points(), args.azimuth, args.elevation, _size(args.size))
    target = Path(args.pov or args.output)
    if target.is_file() and not args.force:  # refused before any drawing, not after
        raise FormatError(str(target), "exists already (use --force to overwrite)")
    animated = args.pov is None and target.suffix.lower() in (".gif", *_VIDEO)
    step = args.every or (max(1, math.ceil(scene.rate_hz / 30.0)) if animated else 1)
    numbers = frames.frame_numbers(scene.frame_count, args.start, args.end, step)
    progress = ProgressBar(f"rendering {target.name}")
    try:
        if args.pov is not None:
            povray.write_scenes(scene, camera, numbers, target, force=args.force, progress=progress)
            what = f"{len(numbers)} POV-Ray scenes in {target}/"
        else:
            drawer = frames.FrameDrawer(scene, camera)
            fps = scene.rate_hz / step
            suffix = target.suffix.lower()
            if suffix == ".gif":
                frames.write_gif(drawer, numbers, target, fps, force=args.force, progress=progress)
                what = f"{target}: {len(numbers)} frames at {fps:g} fps"
            elif suffix in _VIDEO:
                frames.write_video(drawer, numbers, target, fps, force=args.force, progress=progress)
                what = f"{target}: {len(numbers)} frames at {fps:g} fps"
            elif suffix == "" or args.output.endswith("/") or target.is_dir():
                frames.write_png_frames(drawer, numbers, target, force=args.force, progress=progress)
                what = f"{len(numbers)} PNG frames in {target}/"
            else:
                raise UsageError(f"{target}: expected .gif, a video suffix ({', '.join(_VIDEO)}) or a folder")
    except OSError as error:
        raise FormatError(str(target), f"cannot write: {error.strerror or error}") from error
    finally:
        progress.finish()
    print(what)
    return 0

"""``capd fill IN.c3d -o OUT.c3d``: fill the gaps of a C3D file into a new file; no fill numerics here.

``--mode offline`` (default) runs the whole-take fills; ``--mode live`` runs exactly the causal
fill stage the pipeline runs, frame by frame. IN is never written; OUT is refused if it exists
(unless ``--force``). Filled samples are marked in OUT (see ``capd.formats.c3d``). Prints: gaps
found, filled, partly filled, left missing, and the longest.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from capd.donors import donor_candidates, marker_source
from capd.errors import FormatError, UsageError
from capd.formats.c3d import MarkerData, read_c3d, write_c3d
from capd.frame import BoolArray, Channel, ChannelKind, Frame, RigLayout
from capd.processing.fill import fill_offline
from capd.processing.gaps import find_gaps
from capd.rig_context import offline_context
from capd.skeleton import Skeleton, Source, load_sdf
from capd.stages import run_offline
from capd.stages.fill import FillOptions, FillStage, history_frames


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("fill", help="fill the gaps of a C3D file into a new C3D file")
    parser.add_argument("input", help="the C3D file to fill (never changed)")
    parser.add_argument("-o", "--output", required=True, help="the C3D file to write")
    parser.add_argument("--mode", choices=("live", "offline"), default="offline", help="causal stage or whole take")
    parser.add_argument("--sdf", default="cmu-41", help="skeleton definition: a shipped name or a path")
    parser.add_argument("--source", help="the SDF's marker source (default: its first)")
    parser.add_argument("--force", action="store_true", help="replace OUTPUT if it exists")
    parser.set_defaults(func=run)


def check_markers(path: str, take: MarkerData, skeleton: Skeleton, source: Source) -> None:
    """FormatError naming the file when it lacks markers the SDF places on links."""
    present = {source.label_key(label) for label in take.labels}
    absent = [m for m in source.link_of_marker() if m not in present]
    if absent:
        shown = ", ".join(absent[:6]) + (f" and {len(absent) - 6} more" if len(absent) > 6 else "")
        raise FormatError(path, f"lacks {len(absent)} markers that SDF {skeleton.name!r} needs: {shown}")


def fill_live(take: MarkerData, skeleton: Skeleton, source_name: str | None) -> tuple[np.ndarray, BoolArray]:
    """Run the live fill stage over every frame, as the pipeline would."""
    layout = RigLayout("c3d", [Channel(label, ChannelKind.MARKER, "c3d", i) for i, label in enumerate(take.labels)])
    options = FillOptions(source=source_name)
    context = offline_context(layout, take.rate_hz, skeleton, ring_frames=history_frames(options, take.rate_hz) + 1)
    stage = FillStage(options, context)
    period_ns = round(1e9 / take.rate_hz)

    def frames() -> Any:
        for t in range(take.frame_count):
            frame = Frame.empty(take.marker_count, seq=t, t_host_ns=t * period_ns)
            frame.positions = take.positions[t].copy()
            frame.valid = take.valid[t].copy()
            frame.filled = take.filled[t].copy()
            frame.residual = take.residual[t].copy()
            yield frame

    positions = np.zeros_like(take.positions)
    filled = np.zeros_like(take.valid)
    for frame in run_offline([stage], frames(), context):
        positions[frame.seq] = frame.positions
        filled[frame.seq] = frame.filled & ~take.filled[frame.seq]
    return positions, filled


def run(args: argparse.Namespace) -> int:
    source_path, target = Path(args.input), Path(args.output)
    if target.exists() and source_path.exists() and target.resolve() == source_path.resolve():
        raise UsageError(f"{args.output}: is the input; fill writes a new file")
    if target.exists() and not args.force:
        raise FormatError(str(target), "exists already (use --force to overwrite)")
    take = read_c3d(source_path)
    skeleton = load_sdf(args.sdf)
    source = marker_source(skeleton, args.source)
    check_markers(str(source_path), take, skeleton, source)
    on_links = source.link_of_marker()
    placed = {i for i, label in enumerate(take.labels) if source.label_key(label) in on_links}
    gaps = [gap for gap in find_gaps(take.valid) if gap.marker in placed]
    if args.mode == "live":
        positions, filled = fill_live(take, skeleton, args.source)
        methods = None
    else:
        candidates, _ = donor_candidates(skeleton, source, take.labels)
        positions, filled, report = fill_offline(take.positions, take.valid, candidates, take.rate_hz)
        methods = report.by_method()
    write_c3d(
        target,
        take.replace(positions=positions, valid=take.valid | filled, filled=take.filled | filled),
        force=args.force,
    )
    whole = sum(1 for g in gaps if filled[g.start : g.end, g.marker].all())
    partly = sum(1 for g in gaps if filled[g.start : g.end, g.marker].any()) - whole
    longest = max((g.length for g in gaps), default=0)
    summary = (
        f"{target}: {len(gaps)} gaps found, {whole} filled, {partly} partly filled, "
        f"{len(gaps) - whole - partly} left missing; longest {longest} frames ({longest / take.rate_hz:.2f} s)"
    )
    if methods:
        summary += "; by method: " + ", ".join(f"{k} {v}" for k, v in sorted(methods.items()))
    print(summary)
    return 0

"""Stage cost benchmark (live ms per frame for 41 markers, offline × real time); prints figures, not a test.

Not a test: prints figures. The live stages run frame by frame over ``cmu_85_02.c3d`` with two
markers occluded at any moment (so the fill works every frame), with the paper's link angles
and lengths on every frame (``frame.links``); the offline path fills a copy of
the take with 0, 10 and 40 cut gaps and extracts every angle over the whole take, on one core:
the bench re-runs itself with one BLAS thread and times CPU time (``time.process_time``), so
other work on a shared machine does not count and BLAS threads do not spin on the other core.

    .venv/bin/python bench/stages.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from capd.donors import donor_candidates, marker_source
from capd.formats.c3d import MarkerData, read_c3d
from capd.frame import Channel, ChannelKind, Frame, RigLayout
from capd.processing.fill import fill_offline
from capd.rig_context import offline_context
from capd.skeleton import load_sdf
from capd.stages import Stage
from capd.stages.angles import SPEC as ANGLES
from capd.stages.angles import AnglesOptions, JointModel, source_for
from capd.stages.fill import SPEC as FILL
from capd.stages.fill import FillOptions
from capd.stages.smooth import SPEC as SMOOTH
from capd.stages.smooth import SmoothOptions

TAKE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d" / "cmu_85_02.c3d"


def occluded(take: MarkerData, seed: int = 0) -> np.ndarray:
    """``take.valid`` with two markers missing in every frame, changing every half second."""
    rng = np.random.default_rng(seed)
    valid = take.valid.copy()
    block = int(take.rate_hz // 2)
    for start in range(0, take.frame_count, block):
        valid[start : start + block, rng.choice(take.marker_count, 2, replace=False)] = False
    return valid


def live(take: MarkerData, repeat: int) -> None:
    layout = RigLayout("cmu", [Channel(n, ChannelKind.MARKER, "c3d", i) for i, n in enumerate(take.labels)])
    valid = occluded(take)
    context = offline_context(layout, take.rate_hz, load_sdf("cmu-41"), sdf="cmu-41")
    builds: dict[str, Callable[[], Stage]] = {
        "fill": lambda: FILL.build(FillOptions(), context),
        "angles": lambda: ANGLES.build(AnglesOptions(), context),
        "smooth": lambda: SMOOTH.build(SmoothOptions(), context),
    }
    frames = []
    for t in range(take.frame_count):
        frame = Frame.empty(take.marker_count, seq=t)
        frame.positions = take.positions[t].copy()
        frame.valid = valid[t].copy()
        frames.append(frame)
    totals: dict[str, list[float]] = {name: [] for name in builds}
    for _ in range(repeat):
        stages: dict[str, Stage] = {name: make() for name, make in builds.items()}
        for frame in frames:
            current = frame.copy()
            context.ring.push(current)  # as the pipeline does: the ring holds the frame as measured
            for name, stage in stages.items():
                began = time.process_time()
                current = stage.process(current)
                totals[name].append(time.process_time() - began)
    print(f"live stages, {take.marker_count} markers, 2 occluded per frame, {repeat} × {take.frame_count} frames:")
    chain = np.zeros(len(totals["fill"]))
    for name, seconds in totals.items():
        values = np.array(seconds) * 1e3
        chain += values
        print(f"  {name:<7} median {np.median(values):.3f} ms/frame, p99 {np.percentile(values, 99):.3f} ms")
    print(f"  all     median {np.median(chain):.3f} ms/frame, p99 {np.percentile(chain, 99):.3f} ms")


def offline(take: MarkerData, repeat: int, gaps: int) -> None:
    skeleton = load_sdf("cmu-41")
    source = marker_source(skeleton, None)
    candidates, _ = donor_candidates(skeleton, source, take.labels)
    rng = np.random.default_rng(1)
    valid = take.valid.copy()
    for _ in range(gaps):
        length = int(rng.integers(6, 120))
        start = int(rng.integers(20, take.frame_count - length - 20))
        valid[start : start + length, int(rng.integers(take.marker_count))] = False
    duration_s = take.frame_count / take.rate_hz
    best_fill = best_angles = float("inf")
    for _ in range(repeat):
        began = time.process_time()
        positions, filled, _ = fill_offline(take.positions, valid, candidates, take.rate_hz)
        middle = time.process_time()
        model = JointModel(skeleton, source_for(skeleton, None), take.labels)
        angles = model.angles(positions, valid | filled)
        _ = angles.absolute_deg, angles.relative_deg  # worked out when first read
        ended = time.process_time()
        best_fill = min(best_fill, middle - began)
        best_angles = min(best_angles, ended - middle)
    total = best_fill + best_angles
    print(f"offline, {duration_s:.2f} s take with {gaps} gaps of 50 ms to 1 s (best of {repeat}):")
    print(f"  fill   {best_fill * 1e3:7.1f} ms  ({duration_s / best_fill:6.0f}× real time)")
    print(f"  angles {best_angles * 1e3:7.1f} ms  ({duration_s / best_angles:6.0f}× real time)")
    print(f"  both   {total * 1e3:7.1f} ms  ({duration_s / total:6.0f}× real time)")


def main() -> None:
    if os.environ.get("OPENBLAS_NUM_THREADS") != "1":
        os.environ.update(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        os.execv(sys.executable, [sys.executable, *sys.argv])
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--take", type=Path, default=TAKE)
    args = parser.parse_args()
    take = read_c3d(args.take)
    live(take, args.repeat)
    offline(take, args.repeat, gaps=0)
    offline(take, args.repeat, gaps=10)
    offline(take, args.repeat, gaps=40)


if __name__ == "__main__":
    main()

"""Times each motion-library operation per second of a 120 Hz, 31-joint motion (CMU 11_01); not a test.

The motion is the shared ASF/AMC take (597 frames at 120 Hz, 31 joints), repeated end to end to
``--seconds``; each operation runs ``--repeat`` times on one core (BLAS threads pinned to one)
and the best run is reported as milliseconds per second of motion and as a multiple of real
time. The target is every operation at least 100× real time. Writing a file (forward kinematics,
Euler angles) is timed too, for scale, though it is the formats' cost, not the library's. Rows
"+ analog" carry 38 analog channels at 1200 Hz (10 samples a frame), as a gait lab's C3D does.

    .venv/bin/python bench/motion.py [--seconds 20] [--repeat 5]
"""

from __future__ import annotations

import os

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import argparse  # noqa: E402 - after pinning the thread counts the libraries read on import
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from capd.formats.c3d import Analog  # noqa: E402
from capd.formats.convert import load  # noqa: E402
from capd.motion import blending, filtering, joining, timing  # noqa: E402
from capd.motion.clip import Motion, from_take, select, to_take  # noqa: E402
from capd.motion.markers import add_markers  # noqa: E402
from capd.takes.model import TimeMarker  # noqa: E402

AMC = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bvh" / "cmu_11_01.amc"


def long_motion(seconds: float) -> tuple[Motion, object]:
    """The CMU take repeated (directly concatenated) to at least ``seconds``, and its take."""
    data = load(AMC)
    base = from_take(data, str(AMC))
    motion = base
    while motion.duration_s < seconds:
        motion = joining.concatenate(motion, base)
    frames = round(seconds * motion.rate_hz) + 1
    return select(motion, slice(0, frames)), data


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    if not AMC.exists():
        print(f"{AMC} not found (the shared data folder)", file=sys.stderr)
        return 2
    motion, data = long_motion(args.seconds)
    other = timing.warp(motion, [(motion.duration_s / 2, motion.duration_s / 2 * 1.1)])
    other = select(other, slice(0, motion.frame_count))
    every = np.arange(0.5, motion.duration_s - 0.5, 1.0)
    marked = add_markers(motion, [TimeMarker("beat", float(t)) for t in every])
    other_marked = add_markers(
        other, [TimeMarker("beat", float(t) * 1.05) for t in every[every * 1.05 < other.duration_s]]
    )
    other_marked = other_marked.replace(markers=other_marked.markers[: len(marked.markers)])
    marked = marked.replace(markers=marked.markers[: len(other_marked.markers)])
    rng = np.random.default_rng(1)
    samples = rng.standard_normal((motion.frame_count * 10, 38)).astype(np.float32)
    analog = motion.replace(analog=Analog(samples, 10, [f"A{k}" for k in range(38)], motion.rate_hz * 10))
    operations: dict[str, Callable[[], object]] = {
        "cut (middle half)": lambda: timing.cut(motion, motion.duration_s / 4, motion.duration_s * 3 / 4),
        "resample 120 -> 100 Hz": lambda: timing.resample(motion, 100.0),
        "filter lowpass 6 Hz": lambda: filtering.lowpass(motion, 6.0),
        "filter bands (6 gains)": lambda: filtering.bands(motion, [0.5, 0.8, 1.2, 1.5, 1.0, 1.0]),
        "warp (3 keys, 2 displacements)": lambda: timing.warp(
            motion,
            [(1.0, 1.5), (5.0, 5.2), (10.0, 9.0)],
            [
                timing.Displacement("lfemur", 2.0, rotate_deg=(10.0, 0.0, 0.0)),
                timing.Displacement("root", 3.0, move_m=(0.0, 0.0, 0.05)),
            ],
        ),
        "concat, 0.5 s transition": lambda: joining.concatenate(motion, other, 0.5),
        "transition 0.5 s": lambda: joining.transition(motion, other, 0.5),
        "cyclify 0.5 s": lambda: joining.cyclify(motion, 0.5),
        "blend 2 by weights": lambda: blending.blend([motion, other], [0.4, 0.6]),
        "blend 3 by weights": lambda: blending.blend([motion, other, motion], [0.2, 0.5, 0.3]),
        "blend by parts": lambda: blending.blend([motion, other], parts=[(0, "root"), (1, "lowerback")]),
        "blend with --sync": lambda: blending.blend([marked, other_marked], sync=True),
        "resample 120 -> 100 Hz + analog": lambda: timing.resample(analog, 100.0),
        "warp (3 keys) + analog": lambda: timing.warp(analog, [(1.0, 1.5), (5.0, 4.0), (10.0, 10.0)]),
        "concat, 0.5 s transition + analog": lambda: joining.concatenate(analog, analog, 0.5),
        "(writing: to a take, FK + Euler)": lambda: to_take(motion, data),  # type: ignore[arg-type]
    }
    seconds = motion.duration_s
    print(
        f"motion: {motion.frame_count} frames, {len(motion.names)} joints, {motion.rate_hz:g} Hz, {seconds:.1f} s; "
        f"best of {args.repeat}, one core"
    )
    print(f"{'operation':36} {'ms per s of motion':>20} {'x real time':>12}")
    slowest = np.inf
    for name, operation in operations.items():
        operation()  # warm-up (numba kernels, caches)
        best = np.inf
        for _ in range(args.repeat):
            start = time.perf_counter()
            operation()
            best = min(best, time.perf_counter() - start)
        per_second = best / seconds
        factor = 1.0 / per_second
        if not name.startswith("("):
            slowest = min(slowest, factor)
        print(f"{name:36} {per_second * 1e3:20.3f} {factor:12.0f}")
    print(f"slowest library operation: {slowest:.0f}x real time (target: 100x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Gap-fill benchmark on a gap-free real take: prints median RMSE per gap length and cost; not a test.

Cuts random gaps into ``cmu_85_02.c3d`` (single-marker gaps, and whole-link gaps where every
marker of one link goes missing at once), fills them with capd's live and offline fills and with
linear and spline baselines, and scores each gap as the RMSE of the 3-D error over its samples.
Prints the median per length, and microseconds per frame. Protocol as in
``../shared/reference/processing.md`` §1.2 (seed 0, margins of max(L, 12) + 5 frames).

    .venv/bin/python bench/gapfill.py [--gaps 100] [--take PATH]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from capd.donors import donor_candidates, marker_source
from capd.formats.c3d import MarkerData, read_c3d
from capd.frame import BoolArray, FloatArray, Frame
from capd.processing.fill import LiveFiller, fill_offline
from capd.processing.gaps import Gap, linear_fill, spline_fill
from capd.ring import Ring
from capd.skeleton import load_sdf

DEFAULT_TAKE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d" / "cmu_85_02.c3d"
LENGTHS_MS = (50, 100, 250, 500, 1000)
LIVE_WARMUP_S = 2.0


@dataclass(frozen=True)
class Trial:
    markers: tuple[int, ...]
    start: int
    end: int


@dataclass
class Scores:
    errors: dict[str, list[float]]
    seconds: dict[str, float]
    frames: dict[str, int]


class Bench:
    """The take, its donors, and the fills to compare on it."""

    def __init__(self, take: MarkerData, sdf: str) -> None:
        self.take = take
        skeleton = load_sdf(sdf)
        source = marker_source(skeleton, None)
        self.candidates, self.peers = donor_candidates(skeleton, source, take.labels)
        column = {source.label_key(label): i for i, label in enumerate(take.labels)}
        self.links = [
            tuple(column[m] for m in markers if m in column)
            for markers in source.links.values()
            if sum(m in column for m in markers) >= 2
        ]

    def trials(self, frames: int, count: int, whole_link: bool, rng: np.random.Generator) -> list[Trial]:
        margin = max(frames, 12) + 5
        total = self.take.frame_count
        trials = []
        for _ in range(count):
            start = int(rng.integers(margin, total - frames - margin))
            if whole_link:
                markers = self.links[int(rng.integers(len(self.links)))]
            else:
                markers = (int(rng.integers(self.take.marker_count)),)
            trials.append(Trial(markers, start, start + frames))
        return trials

    def cut(self, trial: Trial) -> BoolArray:
        valid = self.take.valid.copy()
        valid[trial.start : trial.end, list(trial.markers)] = False
        return valid

    def live(self, trial: Trial, valid: BoolArray) -> tuple[FloatArray, int]:
        first = max(0, trial.start - int(LIVE_WARMUP_S * self.take.rate_hz))
        filler = LiveFiller(self.candidates, self.take.rate_hz, link_peers=self.peers)
        ring = Ring(filler.history_frames + 1, self.take.marker_count)  # a rig's ring, as a stage reads it
        frame = Frame.empty(self.take.marker_count)
        for t in range(max(0, first - filler.history_frames), first):
            frame.positions, frame.valid = self.take.positions[t], valid[t]
            ring.push(frame)
        out = np.zeros((trial.end - trial.start, len(trial.markers), 3))
        for t in range(first, trial.end):
            frame.positions, frame.valid = self.take.positions[t], valid[t]
            ring.push(frame)
            positions, _ = filler.step(self.take.positions[t], valid[t], ring.history(skip=1))
            if t >= trial.start:
                out[t - trial.start] = positions[list(trial.markers)]
        return out, trial.end - first

    def offline(self, trial: Trial, valid: BoolArray) -> tuple[FloatArray, int]:
        positions, _, _ = fill_offline(self.take.positions, valid, self.candidates, self.take.rate_hz)
        return positions[trial.start : trial.end][:, list(trial.markers)], self.take.frame_count

    def baseline(
        self, fill: Callable[[FloatArray, BoolArray, Gap], FloatArray | None]
    ) -> Callable[[Trial, BoolArray], tuple[FloatArray, int]]:
        def run(trial: Trial, valid: BoolArray) -> tuple[FloatArray, int]:
            columns = [fill(self.take.positions, valid, Gap(m, trial.start, trial.end)) for m in trial.markers]
            values = np.stack([np.full((trial.end - trial.start, 3), np.nan) if c is None else c for c in columns], 1)
            return values, trial.end - trial.start

        return run

    def score(self, trials: list[Trial]) -> Scores:
        methods: dict[str, Callable[[Trial, BoolArray], tuple[FloatArray, int]]] = {
            "live": self.live,
            "offline": self.offline,
            "linear": self.baseline(lambda p, _v, g: linear_fill(p, g)),
            "spline": self.baseline(spline_fill),
        }
        scores = Scores({m: [] for m in methods}, {m: 0.0 for m in methods}, {m: 0 for m in methods})
        for trial in trials:
            valid = self.cut(trial)
            truth = self.take.positions[trial.start : trial.end][:, list(trial.markers)]
            for name, method in methods.items():
                began = time.perf_counter()
                values, frames = method(trial, valid)
                scores.seconds[name] += time.perf_counter() - began
                scores.frames[name] += frames
                error = np.linalg.norm(values - truth, axis=2)
                scores.errors[name].append(float(np.sqrt(np.mean(error**2))) * 1e3)
        return scores


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gaps", type=int, default=100, help="gaps per length and kind")
    parser.add_argument("--take", type=Path, default=DEFAULT_TAKE)
    parser.add_argument("--sdf", default="cmu-41")
    args = parser.parse_args()
    take = read_c3d(args.take)
    bench = Bench(take, args.sdf)
    print(f"{args.take.name}: {take.marker_count} markers, {take.rate_hz:g} Hz, {take.frame_count} frames;")
    print(f"{args.gaps} gaps per length; median RMSE over the gap in mm; cost in µs per frame processed")
    for whole_link in (False, True):
        kind = "whole-link gaps" if whole_link else "single-marker gaps"
        rng = np.random.default_rng(0)
        rows: dict[str, list[str]] = {}
        cost: dict[str, float] = {}
        for length_ms in LENGTHS_MS:
            frames = max(1, round(length_ms * take.rate_hz / 1000))
            scores = bench.score(bench.trials(frames, args.gaps, whole_link, rng))
            for name, errors in scores.errors.items():
                rows.setdefault(name, []).append(f"{np.nanmedian(errors):8.2f}")
                cost[name] = cost.get(name, 0.0) + scores.seconds[name] / max(scores.frames[name], 1) / len(LENGTHS_MS)
        print(f"\n{kind:<20}" + "".join(f"{ms:>6} ms" for ms in LENGTHS_MS) + "    µs/frame")
        for name, cells in rows.items():
            print(f"{name:<20}" + "".join(cells) + f"  {cost[name] * 1e6:10.1f}")


if __name__ == "__main__":
    main()

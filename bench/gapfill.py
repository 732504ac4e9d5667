"""Gap-fill benchmark on gap-free real takes: prints median RMSE per gap length and cost; not a test.

Cuts random gaps into a gap-free take (single-marker gaps, and whole-link gaps where every
marker of one link goes missing at once), fills them with capd's live and offline fills and with
linear and spline baselines, and scores each gap as the RMSE of the 3-D error over its samples.
Prints the median per length, and microseconds per frame. Protocol as in
``../shared/reference/processing.md`` §1.2 (seed 0, margins of max(L, 12) + 5 frames).

Donors come from an SDF's links (``--sdf cmu-41``) or, by default, from the take itself
(``capd.processing.donors``; "links" for whole-link gaps are then a marker and its two most rigid
partners). ``--all`` runs every C3D in ``../shared/data/c3d``: on each, the markers seen in every
frame (model outputs left out) form the gap-free take, and a take with gaps is measured a second
time on every marker with its own gaps kept (``--markers``): gaps are cut only where their marker
was measured, with the margins, and a marker with gaps elsewhere is a donor outside them (a take
of triads whose gap-free markers are mostly alone on their segment). Gap lengths that do not fit are not
measured, and the output says so, as it says when live gaps open before the warm-up a running
stage would have had (a short take). Each take also prints its measurement noise, which no
fill can predict, and what a perfect fill would score against its samples for that reason (a
bound under it is not measurable on the take, and the verdict says so), and whether issue 19's
bounds hold on it; ``--all`` ends with the worst figure per bound.

    .venv/bin/python bench/gapfill.py [--gaps 100] [--take PATH | --all] [--sdf NAME] [--markers both]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from capd.donors import donor_candidates, marker_source
from capd.formats.c3d import MarkerData, model_outputs, read_c3d, seen_in_every_frame
from capd.frame import BoolArray, FloatArray, Frame
from capd.processing.donors import every_other, rank_by_rigidity
from capd.processing.fill import LiveFiller, fill_offline
from capd.processing.gaps import Gap, linear_fill, spline_fill
from capd.ring import Ring
from capd.skeleton import load_sdf

SHARED_C3D = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d"
DEFAULT_TAKE = SHARED_C3D / "cmu_85_02.c3d"
LENGTHS_MS = (50, 100, 250, 500, 1000)
LIVE_WARMUP_S = 2.0
_DRAWS_PER_GAP = 1000  # draws at most per gap kept, on a take whose markers have gaps of their own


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

    def __init__(self, take: MarkerData, sdf: str | None) -> None:
        self.take = take
        if sdf is None:
            self.candidates, peers = rank_by_rigidity(take.positions, take.valid)
            self.live_candidates, self.peers = every_other(take.marker_count)
            self.links = sorted({tuple(sorted({m, *peers[m][:2]})) for m in range(take.marker_count)})
            return
        skeleton = load_sdf(sdf)
        source = marker_source(skeleton, None)
        self.candidates, self.peers = donor_candidates(skeleton, source, take.labels)
        self.live_candidates = self.candidates
        column = {source.label_key(label): i for i, label in enumerate(take.labels)}
        self.links = [
            tuple(column[m] for m in markers if m in column)
            for markers in source.links.values()
            if sum(m in column for m in markers) >= 2
        ]

    def trials(self, frames: int, count: int, whole_link: bool, rng: np.random.Generator) -> list[Trial]:
        """``count`` gaps of ``frames`` drawn where their markers were measured, with a margin
        each side (on a gap-free take every draw is kept; a bounded number of draws otherwise)."""
        margin = max(frames, 12) + 5
        total = self.take.frame_count
        seen_run = np.concatenate([np.zeros((1, self.take.marker_count), dtype=np.int64),
                                   np.cumsum(self.take.valid, axis=0)])  # fmt: skip
        span = frames + 2 * margin
        trials: list[Trial] = []
        for _ in range(count * _DRAWS_PER_GAP):
            if len(trials) == count:
                break
            start = int(rng.integers(margin, total - frames - margin))
            if whole_link:
                markers = self.links[int(rng.integers(len(self.links)))]
            else:
                markers = (int(rng.integers(self.take.marker_count)),)
            measured = seen_run[start + frames + margin, list(markers)] - seen_run[start - margin, list(markers)]
            if np.all(measured == span):
                trials.append(Trial(markers, start, start + frames))
        return trials

    def cut(self, trial: Trial) -> BoolArray:
        valid = self.take.valid.copy()
        valid[trial.start : trial.end, list(trial.markers)] = False
        return valid

    def live(self, trial: Trial, valid: BoolArray) -> tuple[FloatArray, int]:
        first = max(0, trial.start - int(LIVE_WARMUP_S * self.take.rate_hz))
        filler = LiveFiller(self.live_candidates, self.take.rate_hz, link_peers=self.peers)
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


BOUNDS_MM = {("live", 100): 4.0, ("live", 1000): 12.0, ("offline", 100): 0.8, ("offline", 1000): 8.0}
"""Issue 19's bounds on the median RMSE of single-marker gaps, by method and gap length (ms)."""


def noise_floor_mm(take: MarkerData) -> float:
    """The take's measurement noise as a 3-D RMS (median marker), which no fill predicts, so a
    fill scores no better than it against the raw take.

    From the jitter of each marker's distance to its most rigid partner: that distance hardly
    moves from one frame to the next, so its departure from the mean of its neighbouring frames
    is noise, of variance 1.5 × 2σ² for σ per axis and marker, that is the 3-D noise 3σ² itself.
    """
    candidates, _ = rank_by_rigidity(take.positions, take.valid, count=1)
    jitter = []
    for marker, partners in enumerate(candidates):
        if partners:
            distance = np.linalg.norm(take.positions[:, marker] - take.positions[:, partners[0]], axis=1)
            both = take.valid[:, marker] & take.valid[:, partners[0]]
            usable = both[1:-1] & both[:-2] & both[2:]  # three measured frames in a row
            if usable.any():
                residual = distance[1:-1] - 0.5 * (distance[:-2] + distance[2:])
                jitter.append(np.sqrt(np.mean(residual[usable] ** 2)))
    return float(np.median(jitter)) * 1e3 if jitter else float("nan")


def report(take: MarkerData, name: str, sdf: str | None, gaps: int) -> dict[tuple[str, int], float]:
    """Print the tables of one take; returns the single-marker medians the bounds speak of."""
    bench = Bench(take, sdf)
    donors = f"SDF {sdf}" if sdf else "donors from the take"
    print(f"\n{name}: {take.marker_count} markers, {take.rate_hz:g} Hz, {take.frame_count} frames; {donors};")
    print(f"{gaps} gaps per length; median RMSE over the gap in mm; cost in µs per frame processed")
    noise_mm = noise_floor_mm(take)
    print(f"measurement noise (no fill predicts it), median marker: {noise_mm:.2f} mm 3-D RMS")
    medians: dict[tuple[str, int], float] = {}
    notes: list[str] = []
    early: list[str] = []
    warm_up = round(LIVE_WARMUP_S * take.rate_hz)
    for whole_link in (False, True):
        kind = "whole-link gaps" if whole_link else "single-marker gaps"
        rng = np.random.default_rng(0)
        rows: dict[str, list[str]] = {}
        cost: dict[str, float] = {}
        for length_ms in LENGTHS_MS:
            frames = max(1, round(length_ms * take.rate_hz / 1000))
            margin = max(frames, 12) + 5
            if take.frame_count <= frames + 2 * margin:
                for method in ("live", "offline", "linear", "spline"):
                    rows.setdefault(method, []).append(f"{'-':>8}")
                if not whole_link:
                    notes.append(
                        f"{length_ms} ms not measured: the take's {take.frame_count} frames hold no {frames}-frame "
                        f"gap with {margin} frames each side"
                    )
                continue
            trials = bench.trials(frames, gaps, whole_link, rng)
            short = [t.start for t in trials if t.start < warm_up]
            if short and not whole_link:
                early.append(f"{len(short)}/{len(trials)} at {length_ms} ms (from {min(short) / take.rate_hz:.2f} s)")
            scores = bench.score(trials)
            for method, errors in scores.errors.items():
                median = float(np.nanmedian(errors))
                rows.setdefault(method, []).append(f"{median:8.2f}")
                if not whole_link:
                    medians[method, length_ms] = median
                cost[method] = cost.get(method, 0.0) + scores.seconds[method] / max(scores.frames[method], 1) / len(
                    LENGTHS_MS
                )
        print(f"\n{kind:<20}" + "".join(f"{ms:>6} ms" for ms in LENGTHS_MS) + "    µs/frame")
        for method, cells in rows.items():
            print(f"{method:<20}" + "".join(cells) + f"  {cost.get(method, 0.0) * 1e6:10.1f}")
    if early:
        notes.append(
            f"live gaps that open before {LIVE_WARMUP_S:g} s of warm-up (a filler just started, not the running "
            "stage the live bounds speak of): " + ", ".join(early)
        )
    for note in notes:
        print(f"note: {note}")
    floors = {ms: scored_floor_mm(noise_mm, max(1, round(ms * take.rate_hz / 1000))) for ms in LENGTHS_MS}
    print(
        "a perfect fill's median against the recorded samples (their noise alone): "
        + ", ".join(f"{floors[ms]:.2f} at {ms} ms" for ms in LENGTHS_MS)
    )
    print("bounds (single-marker gaps): " + "; ".join(_verdict(key, medians, floors) for key in BOUNDS_MM))
    return medians


def scored_floor_mm(noise_mm: float, frames: int) -> float:
    """The median RMSE a perfect fill scores over ``frames``-frame gaps against samples carrying
    white noise of ``noise_mm`` 3-D RMS: the noise of the hidden samples is in no other sample,
    so no fill predicts it, and the RMSE of ``frames`` samples of it has the median of
    noise × √(χ²(3·frames) / (3·frames))."""
    return noise_mm * float(np.sqrt(chi2.median(3 * frames) / (3 * frames)))


def _verdict(key: tuple[str, int], medians: dict[tuple[str, int], float], floors: dict[int, float]) -> str:
    method, length_ms = key
    if key not in medians:
        return f"{method} {length_ms} ms not measured"
    met = "met" if medians[key] <= BOUNDS_MM[key] else "NOT met"
    if medians[key] > BOUNDS_MM[key] and floors[length_ms] > BOUNDS_MM[key]:
        met += f", under the take's noise floor ({floors[length_ms]:.2f})"
    return f"{method} {length_ms} ms {medians[key]:.2f} ≤ {BOUNDS_MM[key]:g}: {met}"


def views(take: MarkerData, markers: str) -> list[tuple[str, MarkerData]]:
    """The takes to measure: its markers seen in every frame, and (when it has gaps) every marker
    with the gaps it has, so that markers with gaps of their own serve as donors outside them."""
    result = []
    if markers in ("gap-free", "both"):
        result.append(("gap-free markers", seen_in_every_frame(take)))
    if markers in ("every", "both") and not (markers == "both" and take.valid.all()):
        outputs = model_outputs(take)
        keep = [i for i in range(take.marker_count) if i not in outputs]
        every = take.replace(
            labels=[take.labels[i] for i in keep],
            positions=take.positions[:, keep],
            valid=take.valid[:, keep],
            residual=take.residual[:, keep],
            filled=take.filled[:, keep],
            analog=None,
            rotations=None,
        )
        result.append(("every marker, its own gaps kept", every))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gaps", type=int, default=100, help="gaps per length and kind")
    parser.add_argument("--take", type=Path, default=DEFAULT_TAKE)
    parser.add_argument("--all", action="store_true", help="every shared C3D")
    parser.add_argument("--sdf", help="donors from this SDF's links (default: from the take)")
    parser.add_argument(
        "--markers",
        choices=("gap-free", "every", "both"),
        default="both",
        help="measure the markers seen in every frame, every marker with its own gaps, or both",
    )
    args = parser.parse_args()
    paths = sorted(SHARED_C3D.glob("*.c3d")) if args.all else [args.take]
    worst: dict[tuple[str, str, int], tuple[float, str]] = {}
    for path in paths:
        for view, take in views(read_c3d(path), args.markers):
            if take.marker_count < 4:
                print(f"\n{path.name} ({view}): fewer than 4 markers; skipped")
                continue
            for (method, ms), median in report(take, f"{path.name} ({view})", args.sdf, args.gaps).items():
                key = (view, method, ms)
                if (method, ms) in BOUNDS_MM and median > worst.get(key, (-1.0, ""))[0]:
                    worst[key] = (median, path.name)
    if len(paths) > 1:
        for view in sorted({v for v, _, _ in worst}):
            print(f"\nworst over the takes ({view}): " + "; ".join(
                f"{m} {ms} ms {worst[view, m, ms][0]:.2f} ({worst[view, m, ms][1]}, bound {BOUNDS_MM[m, ms]:g})"
                for m, ms in BOUNDS_MM if (view, m, ms) in worst
            ))  # fmt: skip


if __name__ == "__main__":
    main()

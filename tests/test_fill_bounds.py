"""Issue 19's gap-fill bounds on the shared real takes: median RMSE of single-marker gaps cut into
each take's gap-free markers, filled offline (whole take) and live (the filler stepped frame by
frame over a rig's ring, after two seconds of warm-up or from the take's start), on the very
gaps ``bench/gapfill.py`` draws.

Only the bounds a take meets are asserted here; the bench prints every figure, and which bound a
take misses and why (measurement noise above the bound, a take too short for the gap).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from capd.donors import donor_candidates, marker_source
from capd.formats.c3d import MarkerData, model_outputs, read_c3d, seen_in_every_frame
from capd.frame import Frame
from capd.processing.donors import every_other, rank_by_rigidity
from capd.processing.fill import LiveFiller, fill_offline
from capd.ring import Ring
from capd.skeleton import load_sdf

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d"
GAPS = 100  # per length, as bench/gapfill.py draws them: the same gaps, the same medians
LENGTHS_MS = (50, 100, 250, 500, 1000)
WARM_UP_S = 2.0

pytestmark = [
    pytest.mark.skipif(not DATA.is_dir(), reason=f"real takes not found at {DATA}"),
    pytest.mark.slow,
]


@functools.cache
def gap_free(name: str) -> MarkerData:
    """The markers of a shared take seen in every frame, model outputs left out."""
    return seen_in_every_frame(read_c3d(DATA / name))


@functools.cache
def every_marker(name: str) -> MarkerData:
    """Every marker of a shared take with the gaps it has (model outputs left out): markers with
    gaps of their own are donors outside them, as the bench's second view measures."""
    take = read_c3d(DATA / name)
    keep = [i for i in range(take.marker_count) if i not in model_outputs(take)]
    return take.replace(
        labels=[take.labels[i] for i in keep],
        positions=take.positions[:, keep],
        valid=take.valid[:, keep],
        residual=take.residual[:, keep],
        filled=take.filled[:, keep],
    )


def donors(take: MarkerData, sdf: str | None, live: bool) -> tuple[list[list[int]], list[list[int]]]:
    if sdf is not None:
        skeleton = load_sdf(sdf)
        return donor_candidates(skeleton, marker_source(skeleton, None), take.labels)
    return every_other(take.marker_count) if live else rank_by_rigidity(take.positions, take.valid)


def gaps(take: MarkerData, frames: int) -> list[tuple[int, int]]:
    """The bench's single-marker gaps of ``frames`` (its draws, seed 0, 100 per length in turn)."""
    rng = np.random.default_rng(0)
    for length_ms in LENGTHS_MS:
        length = max(1, round(length_ms * take.rate_hz / 1000))
        margin = max(length, 12) + 5
        if take.frame_count <= length + 2 * margin:
            continue
        seen_run = np.concatenate([np.zeros((1, take.marker_count), dtype=np.int64), np.cumsum(take.valid, axis=0)])
        drawn: list[tuple[int, int]] = []
        for _ in range(GAPS * 1000):  # a draw is kept where its marker was measured, margins included
            if len(drawn) == GAPS:
                break
            start = int(rng.integers(margin, take.frame_count - length - margin))
            marker = int(rng.integers(take.marker_count))
            if seen_run[start + length + margin, marker] - seen_run[start - margin, marker] == length + 2 * margin:
                drawn.append((marker, start))
        if length == frames:
            return drawn
    raise AssertionError(f"no {frames}-frame gap fits the take")


def rmse_mm(estimate: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((estimate - truth) ** 2, axis=-1)))) * 1e3


def offline_median(take: MarkerData, frames: int, sdf: str | None) -> float:
    candidates, _ = donors(take, sdf, live=False)
    errors = []
    for marker, start in gaps(take, frames):
        valid = take.valid.copy()
        valid[start : start + frames, marker] = False
        positions, filled, _ = fill_offline(take.positions, valid, candidates, take.rate_hz)
        assert filled[start : start + frames, marker].all()
        assert np.array_equal(positions[valid], take.positions[valid])  # measured samples untouched
        errors.append(
            rmse_mm(positions[start : start + frames, marker], take.positions[start : start + frames, marker])
        )
    return float(np.median(errors))


def live_median(take: MarkerData, frames: int, sdf: str | None) -> float:
    candidates, peers = donors(take, sdf, live=True)
    warm_up = round(WARM_UP_S * take.rate_hz)
    errors = []
    for marker, start in gaps(take, frames):
        valid = take.valid.copy()
        valid[start : start + frames, marker] = False
        filler = LiveFiller(candidates, take.rate_hz, link_peers=peers)
        ring = Ring(filler.history_frames + 1, take.marker_count)  # a rig's ring, as the fill stage reads it
        frame = Frame.empty(take.marker_count)
        first = max(0, start - warm_up)
        for t in range(max(0, first - filler.history_frames), first):  # the ring holds what came before
            frame.positions, frame.valid = take.positions[t], valid[t]
            ring.push(frame)
        estimate = []
        for t in range(first, start + frames):
            frame.positions, frame.valid = take.positions[t], valid[t]
            ring.push(frame)
            positions, filled = filler.step(take.positions[t], valid[t], ring.history(skip=1))
            if t >= start:
                assert filled[marker]
                estimate.append(positions[marker])
        errors.append(rmse_mm(np.array(estimate), take.positions[start : start + frames, marker]))
    return float(np.median(errors))


# Every bound the bench finds met on a take's gap-free markers (bench/gapfill.py --all, and
# --sdf cmu-41), each on the bench's very gaps; the margins are the bench's medians against the bound.
# Not met, so not asserted: live 100 ms on pc_real's and sgi_int's gap-free markers (5.83 and 5.81
# with the live regression, 9.65 without: six of their nine markers have no rigid partner, and every
# gap opens within 1.4 s of the take's start), offline 100 ms on Eb015pr, pc_real and sgi_int (under
# their noise floors, which the bench prints).
OFFLINE_MET = [
    ("cmu_85_02.c3d", None, 100, 0.8),  # 0.73
    ("cmu_85_02.c3d", None, 1000, 8.0),  # 7.65
    ("cmu_85_02.c3d", "cmu-41", 100, 0.8),  # 0.71
    ("cmu_85_02.c3d", "cmu-41", 1000, 8.0),  # 7.14
    ("PiG_Motion-FlatFoot-Full.c3d", None, 100, 0.8),  # 0.10
    ("PiG_Motion-FlatFoot-Full.c3d", None, 1000, 8.0),  # 0.03
    ("Eb015pr.c3d", None, 1000, 8.0),  # 2.69; 100 ms: 1.01, under its noise floor 0.84
]
LIVE_MET = [
    ("cmu_85_02.c3d", None, 100, 4.0),  # 3.08
    ("cmu_85_02.c3d", None, 1000, 12.0),  # 11.26
    ("cmu_85_02.c3d", "cmu-41", 100, 4.0),  # 3.27
    ("cmu_85_02.c3d", "cmu-41", 1000, 12.0),  # 11.45
    ("PiG_Motion-FlatFoot-Full.c3d", None, 100, 4.0),  # 0.56
    ("PiG_Motion-FlatFoot-Full.c3d", None, 1000, 12.0),  # 0.74
    ("Eb015pr.c3d", None, 100, 4.0),  # 1.76
    ("Eb015pr.c3d", None, 1000, 12.0),  # 3.77
]


@pytest.mark.parametrize(("name", "sdf", "length_ms", "bound_mm"), OFFLINE_MET)
def test_offline_fill_meets_the_bound_on_a_shared_take(
    name: str, sdf: str | None, length_ms: int, bound_mm: float
) -> None:
    take = gap_free(name)
    assert offline_median(take, round(length_ms * take.rate_hz / 1000), sdf) <= bound_mm


@pytest.mark.parametrize(("name", "sdf", "length_ms", "bound_mm"), LIVE_MET)
def test_live_fill_meets_the_bound_on_a_shared_take(
    name: str, sdf: str | None, length_ms: int, bound_mm: float
) -> None:
    take = gap_free(name)
    assert live_median(take, round(length_ms * take.rate_hz / 1000), sdf) <= bound_mm


# Bounds met on every marker of a take with gaps, donors keeping their own gaps (the bench's
# second view): the live ones, cheap; the offline fill refills the take's own gaps on every draw.
EVERY_MARKER_LIVE_MET = [
    ("Eb015pr.c3d", 100, 4.0),  # 1.75
    ("Eb015pr.c3d", 1000, 12.0),  # 4.20
    ("pc_real.c3d", 100, 4.0),  # 3.50: triads, every gap within 1 s of the take's start
    ("sgi_int.c3d", 100, 4.0),  # 3.52
]


@pytest.mark.parametrize(("name", "length_ms", "bound_mm"), EVERY_MARKER_LIVE_MET)
def test_live_fill_meets_the_bound_with_donors_that_have_gaps(name: str, length_ms: int, bound_mm: float) -> None:
    take = every_marker(name)
    assert not take.valid.all()  # the donors' own gaps are part of what is measured
    assert live_median(take, round(length_ms * take.rate_hz / 1000), None) <= bound_mm


def test_offline_fill_of_a_noisy_take_beats_every_single_fill_it_blends() -> None:
    """Eb015pr (50 Hz, about 0.5 mm of noise per axis): the blend scored on the take's own stretches
    beats what the rigid fill alone gave (2.6 mm at 100 ms) and the straight line between the borders."""
    take = gap_free("Eb015pr.c3d")
    frames = 5  # 100 ms
    blended = offline_median(take, frames, None)
    lines = []
    for marker, start in gaps(take, frames):
        first, last = take.positions[start - 1, marker], take.positions[start + frames, marker]
        line = first + np.arange(1, frames + 1)[:, None] / (frames + 1) * (last - first)
        lines.append(rmse_mm(line, take.positions[start : start + frames, marker]))
    assert blended < min(2.0, float(np.median(lines)))

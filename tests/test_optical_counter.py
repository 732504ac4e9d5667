"""The cameras' 8-bit frame counter unwrapped against the host clock: right through delays of up to
most of a round, whatever the cameras' lag behind each other, and never back after a long stall;
and a rig's frames numbered back on the simulated studio's grid, as the tests and benchmarks do."""

from __future__ import annotations

import numpy as np

from capd.optical.counter import MARGIN_EXPOSURES, CounterUnwrapper
from capd.simulators import trackir

PERIOD_NS = 1e9 / 120


def arrival(number: int, delay_frames: float) -> int:
    return round((number + delay_frames) * PERIOD_NS)


def test_on_time_exposures_are_numbered_through_many_rounds() -> None:
    unwrap = CounterUnwrapper(PERIOD_NS)
    assert [unwrap(k % 256, arrival(k, 0.3)) for k in range(5, 2000)] == list(range(5, 2000))


def test_cameras_lagging_each_other_by_more_than_half_a_round_agree() -> None:
    """One camera's reader held up 1.5 s (180 exposures) behind the others: the old rule of the
    nearest round took its exposures for ones 76 ahead."""
    unwrap = CounterUnwrapper(PERIOD_NS)
    numbers = []
    for k in range(100, 1100):
        numbers.append((k, unwrap(k % 256, arrival(k, 0.5))))
        if k >= 280:
            late = k - 180
            numbers.append((late, unwrap(late % 256, arrival(k, 0.5))))
    assert all(number == k for k, number in numbers)


def test_a_late_first_exposure_does_not_put_the_others_a_round_back() -> None:
    """The rig's first exposure came half a second late; the ones after it are on time (the first
    exposure is numbered by its counter, so every number here is under a round)."""
    unwrap = CounterUnwrapper(PERIOD_NS)
    assert unwrap(10, arrival(10, 60)) == 10
    assert [unwrap(k % 256, arrival(k, 0.2)) for k in range(71, 400)] == list(range(71, 400))


def test_a_stall_longer_than_a_round_resyncs_to_the_host_clock_and_never_runs_back() -> None:
    """Three seconds (360 exposures) lost to a stall: numbered by the host time, the jump counted
    right; an exposure held up for longer than a round is ambiguous, taken for the newest round."""
    unwrap = CounterUnwrapper(PERIOD_NS)
    before = [unwrap(k % 256, arrival(k, 0.2)) for k in range(100)]
    after = [unwrap(k % 256, arrival(k, 0.2)) for k in range(460, 600)]
    assert before + after == list(range(100)) + list(range(460, 600))
    stale = 600 - 256 - MARGIN_EXPOSURES // 2  # delayed by more than the counter can tell
    assert unwrap(stale % 256, arrival(601, 0.2)) == stale + 256
    assert [unwrap(k % 256, arrival(k, 0.2)) for k in range(601, 700)] == list(range(601, 700))


def test_a_rigs_frames_are_numbered_on_the_simulated_studios_grid() -> None:
    """Frames of a rig started on an hour-old host clock, arriving up to 1.7 s after their
    exposure (or a hair before it, the arrival rounded), one in fifty held up longer than a round:
    each frame's unwrapped device time, a whole number of rounds off, gives its exposure."""
    rng = np.random.default_rng(1)
    numbers = np.arange(432_000, 433_000)
    delays = rng.uniform(-1.0, 200.0, len(numbers))
    delays[::50] = 400.0
    arrivals = np.round((numbers + delays) * PERIOD_NS).astype(np.int64)
    device_times = (numbers - 256 * (numbers[0] // 256 - 1)) * round(PERIOD_NS)  # the rig counts from its first
    assert trackir.exposure_numbers(arrivals.tolist(), device_times.tolist()).tolist() == numbers.tolist()

"""The clock filter: de-jittered host times from bursty, late arrivals of a steady-rate device."""

from __future__ import annotations

import numpy as np

from capd.clock_filter import ClockFilter

PERIOD_NS = 1e9 / 120


def _run(arrivals: np.ndarray, rate_hz: float | None = 120.0) -> tuple[np.ndarray, ClockFilter]:
    clock = ClockFilter(rate_hz)
    return np.array([clock(int(a)) for a in arrivals], dtype=np.int64), clock


def _device(count: int, drift: float = 1.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """True measurement instants and arrivals: 1 ms of link latency plus exponential jitter."""
    rng = np.random.default_rng(seed)
    true = 5e9 + np.arange(count) * PERIOD_NS * drift
    return true, true + 1e6 + rng.exponential(2e6, count)


def test_records_read_four_at_a_time_get_evenly_spaced_times_never_before_their_arrival() -> None:
    true, arrivals = _device(120 * 60)
    burst = np.maximum.accumulate(arrivals).reshape(-1, 4).max(axis=1).repeat(4)  # one time per read
    out, clock = _run(burst)
    settled = slice(240, None)
    assert np.all(out <= burst) and np.all(np.diff(out) >= 0)
    assert np.std(np.diff(burst[settled])) > 10e6  # the raw times jump by the read
    assert np.std(np.diff(out[settled])) < 0.2e6  # the de-jittered ones by a fifth of a millisecond
    error = out[settled] - true[settled]
    assert 0 <= np.median(error) < 3e6 and np.std(error) < 0.5e6  # on the least delayed arrivals
    assert clock.resets == 0 and clock.lost == 0


def test_a_device_clock_running_fast_is_followed() -> None:
    true, arrivals = _device(120 * 120, drift=1.0002)
    out, clock = _run(arrivals)
    assert clock.period_ns is not None and abs(clock.period_ns / (PERIOD_NS * 1.0002) - 1) < 2e-5
    assert np.abs(out[-1000:] - true[-1000:]).max() < 3e6


def test_lost_samples_are_counted_and_the_rate_kept_across_the_hole() -> None:
    true, arrivals = _device(3000)
    kept = np.r_[0:1500, 1512:3000]
    out, clock = _run(arrivals[kept])
    assert clock.lost == 12 and clock.resets == 0
    error = out - true[kept]
    assert np.abs(error[1500:1600]).max() < 5e6  # right away after the hole, not minutes later


def test_a_restart_starts_the_filter_again_and_unknown_rates_are_learnt() -> None:
    true, arrivals = _device(2000)
    restarted = np.r_[arrivals[:1000], arrivals[1000:] - 5e9]  # the host clock stepped back 5 s
    out, clock = _run(restarted, rate_hz=None)
    assert clock.resets == 1
    assert np.all(out <= restarted)
    assert np.abs(out[1500:] - (true[1500:] - 5e9)).max() < 5e6


def test_the_first_samples_pass_through() -> None:
    arrivals = np.array([10, 20, 35], dtype=np.int64) * 1_000_000
    out, _ = _run(arrivals)
    np.testing.assert_array_equal(out, arrivals)

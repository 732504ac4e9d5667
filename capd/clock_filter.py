"""De-jittered host times for a device that samples at a steady rate; pure, no clock of its own.

A device that measures at a steady rate delivers its records late by a varying amount: the
serial or USB link batches them, the OS schedules the reader thread, several records come in
one read and get one arrival time. Like LSL's clock filter, ``ClockFilter`` fits a straight
line, arrival time against sample number, by least squares with exponential forgetting (so it
follows the device's clock drifting against the host's), then lowers it onto the least delayed
arrivals (delays are never negative, so the earliest arrivals are the closest to the truth), and
gives each sample that line's time for its number: evenly spaced, on the host clock.

Rules that keep it honest: a de-jittered time is never later than the arrival (a sample cannot
be used before it came) and always later than the one before; a sample arriving several periods
late means samples were lost (the sample number jumps); one arriving well before the line says
means the device restarted or the host clock jumped (the filter starts again). Until it has seen
a few samples, or with no rate known yet, it passes arrival times through.

Frames keep both: ``t_host_ns`` the de-jittered time and ``t_last_byte_ns`` the raw arrival.
"""

from __future__ import annotations

import math

_WARM_UP = 8  # samples before the line is trusted
_LATE_PERIODS = 4.0  # later than this past the line: samples were lost in between
_EARLY_PERIODS = 4.0  # earlier than this before the line: a restart or a clock step
_FLOOR_CLIMB = 1e-3  # of a period per sample: how fast the least-delay edge may rise


class ClockFilter:
    """Arrival times in, de-jittered times out, one sample at a time (``__call__``).

    The sums of the fit are kept about the newest sample (its number 0, its arrival 0), shifted
    as samples come, so they stay small however long the device runs."""

    def __init__(self, rate_hz: float | None = None, halflife_s: float = 30.0) -> None:
        self.nominal_period_ns = None if not rate_hz else 1e9 / rate_hz
        self.halflife_s = halflife_s
        self.resets = 0
        self.lost = 0  # samples the jumps in arrival say were lost
        self._reset()

    def _reset(self) -> None:
        self._origin_ns: int | None = None  # the newest sample's arrival
        self._count = 0
        self._sums = (0.0, 0.0, 0.0, 0.0, 0.0)  # weight, k, k², t, k·t about the newest sample
        self._last_out: int | None = None
        self._floor: float | None = None  # the least delay seen lately, about the line

    @property
    def period_ns(self) -> float | None:
        """The period the line currently says (or the nominal one, before it can say)."""
        fitted = self._fit()
        return fitted[1] if fitted is not None and self._count >= _WARM_UP else self.nominal_period_ns

    def _fit(self) -> tuple[float, float] | None:
        """The line's time at sample 0 (the newest) and its slope, about the newest sample."""
        weight, k, kk, t, kt = self._sums
        determinant = weight * kk - k * k
        if self._count < 2 or determinant <= 1e-9 * max(weight * kk, 1.0):
            return None
        slope = (weight * kt - k * t) / determinant
        return (t - slope * k) / weight, slope

    def _shift_and_add(self, steps: int, elapsed_ns: float, forget: float) -> None:
        """Move the origin ``steps`` samples and ``elapsed_ns`` on, forget a little, add (0, 0)."""
        weight, k, kk, t, kt = self._sums
        k, t = k - steps * weight, t - elapsed_ns * weight
        kk = self._sums[2] - 2 * steps * self._sums[1] + steps * steps * weight
        kt = self._sums[4] - steps * self._sums[3] - elapsed_ns * self._sums[1] + steps * elapsed_ns * weight
        self._sums = (weight * forget + 1.0, k * forget, kk * forget, t * forget, kt * forget)
        self._count += 1

    def __call__(self, arrival_ns: int) -> int:
        if self._origin_ns is None:
            self._origin_ns = arrival_ns
            self._sums = (1.0, 0.0, 0.0, 0.0, 0.0)
            self._count = 1
            self._last_out = arrival_ns
            return arrival_ns
        elapsed = float(arrival_ns - self._origin_ns)
        period = self.period_ns
        steps = 1
        fitted = self._fit()
        if period is not None and period > 0:
            expected = (fitted[0] + fitted[1]) if fitted is not None and self._count >= _WARM_UP else period
            if elapsed - expected > _LATE_PERIODS * period:
                skipped = round((elapsed - expected) / period)
                self.lost += skipped
                steps += skipped
            elif expected - elapsed > _EARLY_PERIODS * period:
                self.resets += 1
                self._reset()
                return self(arrival_ns)
        forget = 1.0 if period is None else 0.5 ** (period / (self.halflife_s * 1e9))
        self._shift_and_add(steps, elapsed, forget)
        self._origin_ns = arrival_ns
        out = arrival_ns
        fitted = self._fit()
        if fitted is not None and self._count >= _WARM_UP and period is not None:
            # The line runs through the average delay; the samples' times sit on its lower edge,
            # the least delayed arrivals. ``_floor`` follows that edge: down at once, up slowly.
            residual = -fitted[0]
            self._floor = residual if self._floor is None else min(residual, self._floor + _FLOOR_CLIMB * period)
            out = min(arrival_ns, arrival_ns + math.floor(fitted[0] + self._floor))
        if self._last_out is not None and out <= self._last_out:
            out = min(arrival_ns, self._last_out + 1)
        self._last_out = out
        return out

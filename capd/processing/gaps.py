"""Gaps in marker trajectories and the simple whole-take fills (linear, spline, pattern, low-rank); no SDF.

A gap is a run of missing frames of one marker. Every function here takes arrays and returns new
ones; none of them decides which fill a gap deserves (that is ``capd.processing.fill``).
``interpolate_gap`` is the compiled piecewise cubic across one gap that both use: scipy's
interpolators cost a few hundred microseconds each to build, the kernel a few.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from capd.frame import BoolArray, FloatArray
from capd.jit import kernel

IndexArray = npt.NDArray[np.intp]

SPLINE, AKIMA, PCHIP = 0, 1, 2  # ``interpolate_gap``'s methods, as scipy's CubicSpline (not-a-knot), Akima1D, Pchip
_AKIMA_BREAK = 1e-9  # relative to the largest, an Akima weight sum under which the slope is the mean (as scipy)


@dataclass(frozen=True, slots=True)
class Gap:
    """Frames ``start`` (inclusive) to ``end`` (exclusive) of marker ``marker`` are missing."""

    marker: int
    start: int
    end: int

    @property
    def length(self) -> int:
        return self.end - self.start


def find_gaps(valid: BoolArray) -> list[Gap]:
    """Every run of missing samples in ``valid`` (T, N), per marker, in time order."""
    frames, markers = valid.shape
    gaps: list[Gap] = []
    padded = np.zeros((frames + 2, markers), dtype=np.int8)
    padded[1:-1] = ~valid
    edges = np.diff(padded, axis=0)
    for marker in range(markers):
        starts = np.flatnonzero(edges[:, marker] == 1)
        ends = np.flatnonzero(edges[:, marker] == -1)
        gaps.extend(Gap(marker, int(s), int(e)) for s, e in zip(starts, ends, strict=True))
    return gaps


def context_frames(valid: BoolArray, gap: Gap, count: int) -> tuple[IndexArray, IndexArray]:
    """Up to ``count`` valid frames just before and just after ``gap`` (consecutive runs only)."""
    column = valid[:, gap.marker]
    before = np.arange(max(0, gap.start - count), gap.start)
    after = np.arange(gap.end, min(len(column), gap.end + count))
    before = before[np.cumprod(column[before][::-1])[::-1].astype(bool)] if before.size else before
    after = after[np.cumprod(column[after]).astype(bool)] if after.size else after
    return before, after


def linear_fill(positions: FloatArray, gap: Gap) -> FloatArray | None:
    """The straight line between the frames either side of ``gap``; None at a take's edge."""
    if gap.start == 0 or gap.end >= len(positions):
        return None
    first = positions[gap.start - 1, gap.marker]
    last = positions[gap.end, gap.marker]
    fraction = (np.arange(gap.start, gap.end) - (gap.start - 1)) / (gap.length + 1)
    result: FloatArray = first + fraction[:, None] * (last - first)
    return result


def spline_fill(positions: FloatArray, valid: BoolArray, gap: Gap, context: int | None = None) -> FloatArray | None:
    """A cubic spline through ``context`` valid frames each side (default L/2 + 5, as Nexus)."""
    count = gap.length // 2 + 5 if context is None else context
    before, after = context_frames(valid, gap, count)
    if before.size < 2 or after.size < 2:
        return None
    frames = np.concatenate([before, after])
    at = np.arange(gap.start, gap.end, dtype=np.float64)
    return interpolate_gap((frames.astype(np.float64), positions[frames, gap.marker]), before.size, at, SPLINE)


@kernel
def interpolate_gap(nodes: tuple[FloatArray, FloatArray], split: int, at: FloatArray, method: int) -> FloatArray:
    """A piecewise cubic through ``nodes`` (x (S,) increasing, y (S, 3)) read at ``at`` (G,), which
    lie between nodes ``split - 1`` and ``split``: the gap between the frames seen either side.

    ``method``: ``SPLINE`` (not-a-knot, four nodes at least), ``AKIMA`` or ``PCHIP``, with the
    node slopes scipy's interpolators of those names take; two nodes give the straight line.
    """
    x, y = nodes
    slopes = _node_slopes(x, y, method)
    x0, width = x[split - 1], x[split] - x[split - 1]
    out = np.empty((at.size, 3))
    for j in range(3):  # the Hermite cubic of the one interval, in scipy's power form
        secant = (y[split, j] - y[split - 1, j]) / width
        excess = (slopes[split - 1, j] + slopes[split, j] - 2.0 * secant) / width
        c0, c1, c2 = excess / width, (secant - slopes[split - 1, j]) / width - excess, slopes[split - 1, j]
        for g in range(at.size):
            s = at[g] - x0
            out[g, j] = ((c0 * s + c1) * s + c2) * s + y[split - 1, j]
    return out


@kernel
def _node_slopes(x: FloatArray, y: FloatArray, method: int) -> FloatArray:
    """The slope (S, 3) at each node of ``interpolate_gap``'s ``method``."""
    count = x.size
    width = np.empty(count - 1)
    secant = np.empty((count - 1, 3))
    for k in range(count - 1):
        width[k] = x[k + 1] - x[k]
        for j in range(3):
            secant[k, j] = (y[k + 1, j] - y[k, j]) / width[k]
    slopes = np.empty((count, 3))
    if count == 2:
        for j in range(3):
            slopes[0, j] = slopes[1, j] = secant[0, j]
    elif method == SPLINE:
        _spline_slopes(width, secant, slopes)
    elif method == AKIMA:
        _akima_slopes(secant, slopes)
    else:
        _pchip_slopes(width, secant, slopes)
    return slopes


@kernel
def _spline_slopes(width: FloatArray, secant: FloatArray, slopes: FloatArray) -> None:
    """Not-a-knot cubic spline slopes: scipy's tridiagonal system, solved by Thomas's algorithm."""
    count = slopes.shape[0]
    lower, diagonal, upper = np.zeros(count), np.zeros(count), np.zeros(count)
    right = np.zeros((count, 3))
    span = width[0] + width[1]
    diagonal[0], upper[0] = width[1], span
    for j in range(3):
        right[0, j] = ((width[0] + 2.0 * span) * width[1] * secant[0, j] + width[0] ** 2 * secant[1, j]) / span
    for i in range(1, count - 1):
        lower[i], diagonal[i], upper[i] = width[i], 2.0 * (width[i - 1] + width[i]), width[i - 1]
        for j in range(3):
            right[i, j] = 3.0 * (width[i] * secant[i - 1, j] + width[i - 1] * secant[i, j])
    span = width[count - 2] + width[count - 3]
    lower[count - 1], diagonal[count - 1] = span, width[count - 3]
    for j in range(3):
        right[count - 1, j] = (
            width[count - 2] ** 2 * secant[count - 3, j]
            + (2.0 * span + width[count - 2]) * width[count - 3] * secant[count - 2, j]
        ) / span
    for i in range(1, count):
        factor = lower[i] / diagonal[i - 1]
        diagonal[i] -= factor * upper[i - 1]
        for j in range(3):
            right[i, j] -= factor * right[i - 1, j]
    for j in range(3):
        slopes[count - 1, j] = right[count - 1, j] / diagonal[count - 1]
        for i in range(count - 2, -1, -1):
            slopes[i, j] = (right[i, j] - upper[i] * slopes[i + 1, j]) / diagonal[i]


@kernel
def _akima_slopes(secant: FloatArray, slopes: FloatArray) -> None:
    """Akima's slopes, the secants extended by two on each side; scipy's break test spans all three axes."""
    count = slopes.shape[0]
    extended = np.empty((count + 3, 3))
    after, before = np.empty((count, 3)), np.empty((count, 3))
    largest = 0.0
    for j in range(3):  # loops, not array expressions: they compile several times faster
        for k in range(count - 1):
            extended[k + 2, j] = secant[k, j]
        extended[1, j] = 2.0 * extended[2, j] - extended[3, j]
        extended[0, j] = 2.0 * extended[1, j] - extended[2, j]
        extended[count + 1, j] = 2.0 * extended[count, j] - extended[count - 1, j]
        extended[count + 2, j] = 2.0 * extended[count + 1, j] - extended[count, j]
        for k in range(count):
            after[k, j] = abs(extended[k + 3, j] - extended[k + 2, j])
            before[k, j] = abs(extended[k + 1, j] - extended[k, j])
            largest = max(largest, after[k, j] + before[k, j])
    for k in range(count):
        for j in range(3):
            total = after[k, j] + before[k, j]
            if total > _AKIMA_BREAK * largest:
                slopes[k, j] = extended[k + 1, j] + before[k, j] / total * (extended[k + 2, j] - extended[k + 1, j])
            else:
                slopes[k, j] = 0.5 * (extended[k + 3, j] + extended[k, j])


@kernel
def _pchip_slopes(width: FloatArray, secant: FloatArray, slopes: FloatArray) -> None:
    """Fritsch-Butland slopes (weighted harmonic means, 0 at extrema) and Moler's one-sided ends, as scipy."""
    count = slopes.shape[0]
    for k in range(1, count - 1):
        for j in range(3):
            previous, following = secant[k - 1, j], secant[k, j]
            if np.sign(previous) != np.sign(following) or previous == 0.0 or following == 0.0:
                slopes[k, j] = 0.0
            else:
                near, far = 2.0 * width[k] + width[k - 1], width[k] + 2.0 * width[k - 1]
                slopes[k, j] = (near + far) / (near / previous + far / following)
    for j in range(3):
        slopes[0, j] = _pchip_end(width[0], width[1], secant[0, j], secant[1, j])
        slopes[count - 1, j] = _pchip_end(
            width[count - 2], width[count - 3], secant[count - 2, j], secant[count - 3, j]
        )


@kernel
def _pchip_end(width: float, next_width: float, secant: float, next_secant: float) -> float:
    """A one-sided three-point slope at an end, kept from overshooting."""
    slope: float = ((2.0 * width + next_width) * secant - width * next_secant) / (width + next_width)
    if np.sign(slope) != np.sign(secant):
        return 0.0
    if np.sign(secant) != np.sign(next_secant) and abs(slope) > 3.0 * abs(secant):
        return 3.0 * secant
    return slope


def pattern_fill(positions: FloatArray, valid: BoolArray, gap: Gap, donor: int) -> FloatArray | None:
    """Vicon's pattern fill: the marker copies ``donor``'s deviation from its own straight line."""
    if gap.start == 0 or gap.end >= len(positions):
        return None
    span = np.arange(gap.start - 1, gap.end + 1)
    if not valid[span, donor].all():
        return None
    own = linear_fill(positions, gap)
    donor_line = linear_fill(positions, Gap(donor, gap.start, gap.end))
    if own is None or donor_line is None:
        return None
    result: FloatArray = own - donor_line + positions[gap.start : gap.end, donor]
    return result


def low_rank_fill(positions: FloatArray, valid: BoolArray, energy: float = 0.995, ridge: float = 1e-3) -> FloatArray:
    """Missing samples predicted from the other markers by principal-component regression.

    Coordinates are taken about the centroid of the markers seen in every frame (the body moves
    through the room; its shape is what correlates). The principal components (``energy`` of
    the variance) come from the frames where every
    marker is seen, on coordinates z-scored over their valid frames. Each frame with missing
    markers is projected onto them from its known coordinates (ridge least squares) and the
    missing coordinates are read back. Returns the whole array; only missing entries change.
    Frames whose every coordinate is missing, or a take with too few complete frames, are
    returned unchanged (still missing).
    """
    frames, markers = valid.shape
    always = valid.all(axis=0)
    centre = positions[:, always].mean(axis=1, keepdims=True) if always.any() else np.zeros((frames, 1, 3))
    matrix = (positions - centre).reshape(frames, markers * 3)
    known = np.repeat(valid, 3, axis=1)
    counts = np.maximum(known.sum(axis=0), 1)
    mean = np.where(known, matrix, 0.0).sum(axis=0) / counts
    scale = np.sqrt(np.where(known, (matrix - mean) ** 2, 0.0).sum(axis=0) / counts)
    scale[scale < 1e-9] = 1.0
    work = (matrix - mean) / scale
    complete = known.all(axis=1)
    result = matrix.copy()
    if complete.sum() < 10:
        return positions.copy()
    result_centre = np.broadcast_to(centre, positions.shape).reshape(frames, markers * 3)
    _, s, vt = np.linalg.svd(work[complete], full_matrices=False)
    share = np.cumsum(s**2) / max(float((s**2).sum()), 1e-30)
    rank = int(np.searchsorted(share, energy) + 1)
    basis = vt[:rank].T  # (3N, r)
    patterns: dict[bytes, list[int]] = {}
    for t in np.flatnonzero(~complete):
        patterns.setdefault(known[t].tobytes(), []).append(int(t))
    for rows in patterns.values():
        seen = known[rows[0]]
        if not seen.any():
            continue
        a = basis[seen]
        gram = a.T @ a + ridge * np.eye(rank)
        coefficients = np.linalg.solve(gram, a.T @ work[rows][:, seen].T)  # (r, len(rows))
        estimate = (basis[~seen] @ coefficients).T
        result[np.ix_(np.asarray(rows, dtype=np.intp), np.flatnonzero(~seen))] = estimate * scale[~seen] + mean[~seen]
    filled: FloatArray = (result + result_centre).reshape(frames, markers, 3)
    return np.where(valid[:, :, None], positions, filled)

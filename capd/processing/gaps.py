"""Gaps in marker trajectories and the simple whole-take fills (linear, spline, pattern, low-rank); no SDF.

A gap is a run of missing frames of one marker. Every function here takes arrays and returns new
ones; none of them decides which fill a gap deserves (that is ``capd.processing.fill``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.interpolate import CubicSpline

from capd.frame import BoolArray, FloatArray

IndexArray = npt.NDArray[np.intp]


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
    spline = CubicSpline(frames, positions[frames, gap.marker], axis=0)
    result: FloatArray = spline(np.arange(gap.start, gap.end))
    return result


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

"""Compiled loops of the motion library (multiresolution band filtering); no motion types, no numpy calls per frame.

Bruderlin & Williams' pyramid is a B-spline smoothing repeated with its taps twice as far apart
at each level; as numpy slices each level is a dozen passes over the curves, as a loop one.
"""

from __future__ import annotations

import numpy as np

from capd.frame import FloatArray
from capd.jit import kernel

_TAPS = (1.0 / 16.0, 4.0 / 16.0, 6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0)


@kernel
def _mirrored(index: int, count: int) -> int:
    """``index`` reflected into ``0 … count − 1`` about the ends (… b a | a b c | c b …)."""
    while index < 0 or index >= count:
        index = -index - 1 if index < 0 else 2 * count - index - 1
    return index


@kernel
def band_sum(curves: FloatArray, gains: FloatArray) -> FloatArray:
    """Curves (T, C) rebuilt from their bands, each times its gain: ``gains[k]`` for the band
    between smoothing levels k and k + 1 (finest first), the last gain for the coarsest level."""
    frames, width = curves.shape
    levels = gains.shape[0] - 1
    level = curves.copy()
    coarser = np.empty_like(curves)
    total = np.zeros_like(curves)
    spacing = 1
    for k in range(levels):
        for t in range(frames):
            for c in range(width):
                coarser[t, c] = 0.0
            for i in range(5):
                source = _mirrored(t + (i - 2) * spacing, frames)
                weight = _TAPS[i]
                for c in range(width):
                    coarser[t, c] += weight * level[source, c]
        gain = gains[k]
        for t in range(frames):
            for c in range(width):
                total[t, c] += gain * (level[t, c] - coarser[t, c])
        level, coarser = coarser, level
        spacing *= 2
    last = gains[levels]
    for t in range(frames):
        for c in range(width):
            total[t, c] += last * level[t, c]
    return total


@kernel
def slerp_rows(first: FloatArray, second: FloatArray, share: FloatArray, small_angle: float) -> FloatArray:
    """Row by row, the rotation ``share`` of the way from ``first`` (N, 4) to ``second`` (N, 4),
    ``second`` turned onto ``first``'s hemisphere; below ``small_angle`` a normalised lerp."""
    rows = first.shape[0]
    result = np.empty_like(first)
    for n in range(rows):
        dot = 0.0
        for i in range(4):
            dot += first[n, i] * second[n, i]
        sign = 1.0
        if dot < 0.0:
            sign = -1.0
            dot = -dot
        dot = min(dot, 1.0)
        angle = np.arccos(dot)
        sine = np.sin(angle)
        t = share[n]
        if sine < small_angle:
            w0 = 1.0 - t
            w1 = t
        else:
            w0 = np.sin((1.0 - t) * angle) / sine
            w1 = np.sin(t * angle) / sine
        w1 *= sign
        norm = 0.0
        for i in range(4):
            value = w0 * first[n, i] + w1 * second[n, i]
            result[n, i] = value
            norm += value * value
        norm = np.sqrt(norm)
        for i in range(4):
            result[n, i] /= norm
    return result

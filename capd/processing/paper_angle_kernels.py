"""The compiled loop of the paper's link angles over (T, L, 3) link vectors; the formulas' one home.

``capd.processing.paper_angles`` states the angles and calls this; a live frame is T = 1, where
numpy's per-call overhead cost more than the stage's whole rotation solve.
"""

from __future__ import annotations

import math

import numpy as np

from capd.frame import FloatArray
from capd.jit import kernel
from capd.processing.gaps import IndexArray


@kernel
def link_angle_series(links: FloatArray, entering: IndexArray, min_projection: float) -> tuple[FloatArray, FloatArray]:
    """Absolute and relative angles (T, L, 3), degrees, planes XY, YZ, ZX (plane p spans axes p
    and p + 1 mod 3), of links (T, L, 3), relative from link ``entering[l]`` (-1: none) to l;
    NaN where a projection is shorter than ``min_projection`` or a link is NaN."""
    frames, count = links.shape[0], links.shape[1]
    absolute = np.full((frames, count, 3), np.nan)
    relative = np.full((frames, count, 3), np.nan)
    limit = min_projection * min_projection
    for t in range(frames):
        for link in range(count):
            before = entering[link]
            for plane in range(3):
                first, second = plane, (plane + 1) % 3
                b1, b2 = links[t, link, first], links[t, link, second]
                if not b1 * b1 + b2 * b2 >= limit:  # also false for NaN
                    continue
                angle = math.degrees(math.atan2(b2, b1))
                absolute[t, link, plane] = angle + 360.0 if angle < 0.0 else angle
                if before < 0:
                    continue
                a1, a2 = links[t, before, first], links[t, before, second]
                if not a1 * a1 + a2 * a2 >= limit:
                    continue
                # From the joint: u = -a towards the previous joint, v = b towards the next one.
                leftness = a1 * b2 - a2 * b1  # twice the signed area of (A_{i-1}, A_i, A_{i+1})
                alpha = math.degrees(math.atan2(abs(leftness), -(a1 * b1 + a2 * b2)))
                relative[t, link, plane] = alpha if leftness >= 0.0 else 360.0 - alpha
    return absolute, relative

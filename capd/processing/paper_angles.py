"""The 1997 paper's link angles (plane projections, leftness-signed relative angles); no rotations.

This is not a rotation decomposition (twist about a link is lost; see ``capd.processing.rotations``).
A link is the vector from its proximal joint to its distal one. Its absolute angles are the
directions of its projections on the XY, YZ and ZX planes of a frame at its proximal joint (capd's
axes: X forward, Y left, Z up), each measured from the plane's first axis towards its second
(atan2(v₂, v₁)), in [0°, 360°).

The relative angle at joint A_i, between the link that enters it (a = A_i − A_{i−1}) and one that
leaves it (b = A_{i+1} − A_i), is the paper's: in each plane, α is the angle between the two unit
vectors *from* A_i, u = A_{i−1} − A_i = −a and v = A_{i+1} − A_i = b, so a straight limb reads
180° and a limb folded back on itself 0°. When the triple (A_{i−1}, A_i, A_{i+1}) has negative
area (the leftness test: the plane's component of a × b, twice the triangle's signed area, is
negative) the angle is 360° − α. α is computed as atan2(|u × v|, u · v), which is well conditioned
near 0° and 180° where acos is not. This is not the turning angle between the two links (straight
= 0°), which equals (180° − relative) mod 360°.

A projection shorter than ``min_projection`` makes that plane's angles NaN: a link seen end-on
has no direction in that plane.
"""

from __future__ import annotations

import numpy as np

from capd.frame import BoolArray, FloatArray
from capd.processing.gaps import IndexArray

PLANES: tuple[tuple[str, int, int], ...] = (("xy", 0, 1), ("yz", 1, 2), ("zx", 2, 0))


_FIRST = np.array([first for _, first, _ in PLANES], dtype=np.intp)
_SECOND = np.array([second for _, _, second in PLANES], dtype=np.intp)


def absolute_angles(links: FloatArray, min_projection: float) -> FloatArray:
    """Degrees (..., 3) for planes XY, YZ, ZX of link vectors (..., 3); NaN where degenerate."""
    u, v = links[..., _FIRST], links[..., _SECOND]
    return _absolute(u, v, u * u + v * v >= min_projection**2)


def relative_angles(entering: FloatArray, leaving: FloatArray, min_projection: float) -> FloatArray:
    """The paper's relative angles, degrees (..., 3) in [0, 360) per plane (straight = 180°), at the
    joint between link ``entering`` (into the joint) and link ``leaving`` (out of it); NaN where
    degenerate."""
    a1, a2 = entering[..., _FIRST], entering[..., _SECOND]
    b1, b2 = leaving[..., _FIRST], leaving[..., _SECOND]
    limit = min_projection**2
    return _relative(a1, a2, b1, b2, (a1 * a1 + a2 * a2 >= limit) & (b1 * b1 + b2 * b2 >= limit))


def link_angles(links: FloatArray, entering: IndexArray, min_projection: float) -> tuple[FloatArray, FloatArray]:
    """``absolute_angles`` of links (T, L, 3) and their ``relative_angles`` from link ``entering[l]``
    to link l (NaN where ``entering[l]`` is -1), from one projection of the links."""
    u, v = links[..., _FIRST], links[..., _SECOND]
    long_enough = u * u + v * v >= min_projection**2
    both_long = long_enough[:, entering] & long_enough & (entering >= 0)[:, None]
    return _absolute(u, v, long_enough), _relative(u[:, entering], v[:, entering], u, v, both_long)


def _absolute(u: FloatArray, v: FloatArray, long_enough: BoolArray) -> FloatArray:
    angle = np.degrees(np.arctan2(v, u))
    angle = np.where(angle < 0.0, angle + 360.0, angle)
    result: FloatArray = np.where(long_enough, angle, np.nan)
    return result


def _relative(a1: FloatArray, a2: FloatArray, b1: FloatArray, b2: FloatArray, long_enough: BoolArray) -> FloatArray:
    # u = -a (towards the previous joint), v = b (towards the next one): u × v = -(a × b), u · v = -(a · b).
    leftness = a1 * b2 - a2 * b1  # twice the signed area of the triple (A_{i-1}, A_i, A_{i+1})
    alpha = np.degrees(np.arctan2(np.abs(leftness), -(a1 * b1 + a2 * b2)))
    angle = np.where(leftness >= 0.0, alpha, 360.0 - alpha)  # leftness < 0 means alpha > 0: below 360
    result: FloatArray = np.where(long_enough, angle, np.nan)
    return result


def robust_lengths(links: FloatArray, valid: BoolArray) -> FloatArray:
    """Per link, the median length over the frames where it is valid: (T, L, 3) → (L,), NaN if never."""
    lengths = np.where(valid, np.linalg.norm(links, axis=-1), np.nan)
    result: FloatArray = np.full(links.shape[1], np.nan)
    seen = np.any(valid, axis=0)
    result[seen] = np.nanmedian(lengths[:, seen], axis=0)
    return result


def first_lengths(links: FloatArray) -> FloatArray:
    """Per link, its length in the first frame where it is seen, as the paper estimates limb
    lengths: (T, L, 3) with NaN where unseen → (L,), NaN if never seen."""
    lengths = np.linalg.norm(links, axis=-1)
    seen = np.isfinite(lengths)
    first = np.argmax(seen, axis=0)
    result: FloatArray = np.where(seen.any(axis=0), lengths[first, np.arange(lengths.shape[1])], np.nan)
    return result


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
from capd.processing.paper_angle_kernels import link_angle_series

PLANES: tuple[tuple[str, int, int], ...] = (("xy", 0, 1), ("yz", 1, 2), ("zx", 2, 0))


def absolute_angles(links: FloatArray, min_projection: float) -> FloatArray:
    """Degrees (..., 3) for planes XY, YZ, ZX of link vectors (..., 3); NaN where degenerate."""
    flat = np.ascontiguousarray(links, dtype=np.float64).reshape(-1, 1, 3)
    absolute, _ = link_angle_series(flat, _NO_ENTERING, float(min_projection))
    result: FloatArray = absolute.reshape(np.shape(links))
    return result


def relative_angles(entering: FloatArray, leaving: FloatArray, min_projection: float) -> FloatArray:
    """The paper's relative angles, degrees (..., 3) in [0, 360) per plane (straight = 180°), at the
    joint between link ``entering`` (into the joint) and link ``leaving`` (out of it); NaN where
    degenerate."""
    pair = np.stack(np.broadcast_arrays(np.asarray(entering, np.float64), np.asarray(leaving, np.float64)), axis=-2)
    _, relative = link_angle_series(np.ascontiguousarray(pair.reshape(-1, 2, 3)), _PAIR, float(min_projection))
    result: FloatArray = relative[:, 1].reshape((*pair.shape[:-2], 3))
    return result


def link_angles(links: FloatArray, entering: IndexArray, min_projection: float) -> tuple[FloatArray, FloatArray]:
    """``absolute_angles`` of links (T, L, 3) and their ``relative_angles`` from link ``entering[l]``
    to link l (NaN where ``entering[l]`` is -1)."""
    absolute, relative = link_angle_series(
        np.ascontiguousarray(links, dtype=np.float64), np.asarray(entering, dtype=np.intp), float(min_projection)
    )
    return absolute, relative


_NO_ENTERING = np.array([-1], dtype=np.intp)
_PAIR = np.array([-1, 0], dtype=np.intp)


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


class RunningLengths:
    """Per link, live: the paper's first-frame length (the first frame the link is measured in)
    and a robust running length, the median of its last ``window`` measured lengths.

    The medians are refreshed one link per frame, in turn, so a frame costs one median of
    ``window`` values rather than one per link; a link's robust length is at most L frames old
    (its first measurement stands in until its turn comes).
    """

    def __init__(self, links: int, window: int) -> None:
        self.first: FloatArray = np.full(links, np.nan)
        self.robust: FloatArray = np.full(links, np.nan)
        self._history: FloatArray = np.full((window, links), np.nan)
        self._written = 0

    def update(self, lengths: FloatArray) -> None:
        """Take one frame's measured lengths (L,), NaN where a link is not measured."""
        seen = np.isfinite(lengths)
        new = seen & np.isnan(self.first)
        self.first[new] = lengths[new]
        self.robust[new] = lengths[new]
        self._history[self._written % len(self._history)] = lengths
        link = self._written % len(self.first) if len(self.first) else 0
        self._written += 1
        if len(self.first):
            column = self._history[:, link]
            measured = column[np.isfinite(column)]
            if len(measured):
                self.robust[link] = float(np.median(measured))

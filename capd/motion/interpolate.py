"""Rotations interpolated as rotations (slerp on one hemisphere) and motions sampled at any times; no operations.

Quaternions are scalar-last arrays broadcast over leading axes. q and −q are one rotation, so
every interpolation first turns the second operand onto the first's hemisphere; angles are never
interpolated as Euler angles.
"""

from __future__ import annotations

import numpy as np

from capd.frame import FloatArray
from capd.motion.analog import TimeMap, retimed
from capd.motion.clip import TIME_TOLERANCE_S, Motion
from capd.motion.kernels import slerp_rows
from capd.processing.rotations import kernel_input

_SMALL_ANGLE = 1e-6  # below this sin(θ) is θ to float precision: lerp, then normalise


def slerp(q0: FloatArray, q1: FloatArray, t: FloatArray | float) -> FloatArray:
    """The rotation a share ``t`` of the way from ``q0`` to ``q1`` (t broadcast over q's leading axes)."""
    first, second = np.broadcast_arrays(q0, q1)
    shape = first.shape
    share = np.broadcast_to(np.asarray(t, dtype=np.float64), shape[:-1])
    result = slerp_rows(
        kernel_input(first.reshape(-1, 4), np.float64),
        kernel_input(second.reshape(-1, 4), np.float64),
        kernel_input(share.reshape(-1), np.float64),
        _SMALL_ANGLE,
    )
    return result.reshape(shape)


def smoothstep(u: FloatArray) -> FloatArray:
    """3u² − 2u³ on [0, 1]: a blend weight that starts and ends with zero slope."""
    clipped = np.clip(u, 0.0, 1.0)
    eased: FloatArray = clipped * clipped * (3.0 - 2.0 * clipped)
    return eased


def window_weights(frames: int) -> FloatArray:
    """The share of the second motion over a window of ``frames`` frames: eased from just above 0
    to just below 1, so the frame before the window is all first and the one after all second."""
    return smoothstep((np.arange(frames) + 1.0) / (frames + 1.0))


def sample(
    motion: Motion, times_s: FloatArray, rate_hz: float | None = None, source_time: TimeMap | None = None
) -> Motion:
    """The motion at ``times_s`` (clamped to its span): positions linear, rotations slerped.

    A time on a frame (within a nanosecond) gives that frame exactly; a sample between a valid
    and a missing one is missing; residuals and fill flags come from the nearest frame. Analog
    channels are re-timed for frames at ``rate_hz`` (default the motion's) through
    ``source_time`` (output seconds to source seconds; default linear between the frames' times,
    on at their last step's speed). Markers are the caller's to move.
    """
    position = np.clip(np.asarray(times_s, dtype=np.float64) * motion.rate_hz, 0.0, motion.frame_count - 1)
    nearest = np.rint(position)
    on_frame = np.abs(position - nearest) < TIME_TOLERANCE_S * motion.rate_hz
    position = np.where(on_frame, nearest, position)
    before = np.minimum(np.floor(position).astype(np.intp), motion.frame_count - 1)
    after = np.minimum(before + 1, motion.frame_count - 1)
    share = position - before
    share_column = share[:, None]
    positions = (1.0 - share_column[..., None]) * motion.positions[before]
    positions += share_column[..., None] * motion.positions[after]
    rotations = motion.rotations[before]
    between = share > 0.0
    if motion.rotates and np.any(between):
        rotations = rotations.copy()
        rotations[between] = slerp(rotations[between], motion.rotations[after[between]], share[between, None])
    valid = motion.valid[before] & (on_frame[:, None] | motion.valid[after])
    near = nearest.astype(np.intp)
    rate = motion.rate_hz if rate_hz is None else rate_hz
    analog = None
    if motion.analog is not None:
        mapping = source_time or _frame_time_map(np.asarray(times_s, dtype=np.float64), rate)
        analog = retimed(motion.analog, motion.rate_hz, rate, len(times_s), mapping)
    return motion.replace(
        rotations=rotations,
        positions=positions,
        valid=valid,
        residual=motion.residual[near],
        filled=motion.filled[near],
        analog=analog,
    )


def _frame_time_map(times_s: FloatArray, rate_hz: float) -> TimeMap:
    """Output seconds to source seconds, linear between output frames (frame ``k`` at ``k / rate_hz``)
    taken to ``times_s``, and on at the last step's speed after the last frame."""
    frames = np.arange(len(times_s)) / rate_hz
    speed = (times_s[-1] - times_s[-2]) * rate_hz if len(times_s) > 1 else 1.0

    def source(t: FloatArray) -> FloatArray:
        mapped: FloatArray = np.interp(t, frames, times_s) + np.maximum(t - frames[-1], 0.0) * speed
        return mapped

    return source

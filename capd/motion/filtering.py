"""Filters over a motion's curves: zero-phase low-pass and multiresolution bands (Bruderlin & Williams 1995); no timing.

Both work on every selected channel's position curve (when it moves) and rotation curve, the
rotations as their quaternion components with signs made continuous (q and −q are one rotation)
and normalised afterwards, so a filter never passes through Euler angles. Missing samples are
bridged linearly for the filter and stay missing.

Multiresolution filtering follows Bruderlin & Williams: a Gaussian pyramid by repeated
smoothing with the B-spline kernel (1 4 6 4 1)/16, expanded by inserting zeros at each level
instead of subsampling the signal; the bands are the differences between levels, and the motion
is rebuilt as the sum of the bands, each times its gain, plus the coarsest level times the last
gain. With n gains there are n − 1 bands and the coarsest level; all ones give the input back.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from scipy.signal import butter, sosfiltfilt

from capd.errors import FormatError, UsageError
from capd.frame import BoolArray, FloatArray
from capd.motion.clip import Motion
from capd.motion.kernels import band_sum
from capd.processing.rotations import continuous_signs, kernel_input

LOWPASS_ORDER = 2  # Butterworth order; run forwards and backwards, so 4 in effect, no phase lag


def channels(motion: Motion, joints: Sequence[str] | None) -> list[int]:
    """Indices of ``joints`` (all channels when None); FormatError naming one the motion lacks."""
    if joints is None:
        return list(range(len(motion.names)))
    missing = [j for j in joints if j not in motion.names]
    if missing:
        raise FormatError(motion.name, f"has no joint or channel {', '.join(missing)} (--joints)")
    return [motion.names.index(j) for j in joints]


def lowpass(motion: Motion, cutoff_hz: float, joints: Sequence[str] | None = None) -> Motion:
    """A zero-phase Butterworth low-pass at ``cutoff_hz`` over the selected channels."""
    nyquist = motion.rate_hz / 2.0
    if not math.isfinite(cutoff_hz) or not 0 < cutoff_hz < nyquist:
        raise FormatError(
            motion.name, f"--lowpass {cutoff_hz:g} Hz must lie between 0 and half its rate ({nyquist:g} Hz)"
        )
    if motion.frame_count < 2:
        return motion
    sos = butter(LOWPASS_ORDER, cutoff_hz / nyquist, output="sos")
    padding = min(3 * (2 * len(sos) + 1), motion.frame_count - 1)

    def smooth(curves: FloatArray) -> FloatArray:
        filtered: FloatArray = sosfiltfilt(sos, curves, axis=0, padlen=padding)
        return filtered

    return _apply(motion, channels(motion, joints), smooth)


def bands(motion: Motion, gains: Sequence[float], joints: Sequence[str] | None = None) -> Motion:
    """Bruderlin & Williams multiresolution filtering: ``gains`` from the finest band to the coarsest level."""
    if not gains:
        raise UsageError("--bands: give at least one gain")
    if not all(math.isfinite(g) for g in gains):
        raise UsageError("--bands: gains must be numbers")
    gain_array = np.asarray(gains, dtype=np.float64)

    def rebuilt(curves: FloatArray) -> FloatArray:
        flat = kernel_input(curves.reshape(len(curves), -1), np.float64)
        return band_sum(flat, gain_array).reshape(curves.shape)

    return _apply(motion, channels(motion, joints), rebuilt)


def _apply(motion: Motion, picked: list[int], operation: Callable[[FloatArray], FloatArray]) -> Motion:
    """``operation`` over the picked channels' moving position curves and their rotation curves."""
    positions = motion.positions.copy()
    rotations = motion.rotations.copy()
    spread = np.ptp(motion.positions[:, picked], axis=0).max(axis=-1) if picked else np.zeros(0)
    moving = [i for i, moves in zip(picked, spread > 0, strict=True) if moves]
    if moving:
        positions[:, moving] = operation(_bridged(positions[:, moving], motion.valid[:, moving]))
    if motion.rotates and picked:
        quaternions = continuous_signs(rotations[:, picked])
        filtered = operation(_bridged(quaternions, motion.valid[:, picked]))
        rotations[:, picked] = filtered / np.linalg.norm(filtered, axis=-1, keepdims=True)
    if not motion.valid.all():
        positions = np.where(motion.valid[..., None], positions, motion.positions)
        rotations = np.where(motion.valid[..., None], rotations, motion.rotations)
    return motion.replace(positions=positions, rotations=rotations)


def _bridged(curves: FloatArray, valid: BoolArray) -> FloatArray:
    """(T, K, D) curves with each channel's missing samples interpolated linearly (held at the ends)."""
    if valid.all():
        return curves
    result = curves.copy()
    frames = np.arange(len(curves))
    for k in range(curves.shape[1]):
        known = valid[:, k]
        if known.any() and not known.all():
            for d in range(curves.shape[2]):
                result[:, k, d] = np.interp(frames, frames[known], curves[known, k, d])
    return result

"""Smoothing filters, One Euro (live) and zero-phase Butterworth (offline), on positions and rotations; no stage.

Rotations are filtered in tangent space, never as Euler angles or raw quaternion components:
One Euro steps each rotation towards the new one along the geodesic (a fraction of the
rotation vector between them); Butterworth filters the rotation vectors of each sample relative
to a smooth reference (the sign-continuous, normalised mean path), then maps them back.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import butter, sosfiltfilt
from scipy.spatial.transform import Rotation

from capd.frame import BoolArray, FloatArray
from capd.jit import kernel
from capd.processing.rotation_kernels import compose, normalise, quaternion_of_vector, rotation_vector
from capd.processing.rotations import continuous_signs, kernel_input

_TWO_PASS_CORRECTION = 0.8022  # Winter: (2^(1/2) - 1)^(1/4) for a 2nd-order filter run twice


class OneEuro:
    """One Euro filters (Casiez, Roussel & Vogel 2012) over N channels of positions and rotations.

    The cutoff is ``min_cutoff_hz + beta * speed`` with the speed itself low-passed at
    ``d_cutoff_hz``; the speed is taken against the previous *filtered* value.
    """

    def __init__(
        self,
        channels: int,
        rate_hz: float,
        *,
        min_cutoff_hz: float = 1.0,
        beta: float = 0.0,
        d_cutoff_hz: float = 1.0,
        rotating: BoolArray | None = None,
    ) -> None:
        """``rotating`` marks the channels whose rotations are filtered (default all)."""
        self.settings = (1.0 / rate_hz, min_cutoff_hz, beta, d_cutoff_hz)
        self.position = np.zeros((channels, 3))
        self.position_speed = np.zeros((channels, 3))
        self.rotation = np.tile([0.0, 0.0, 0.0, 1.0], (channels, 1))
        self.rotation_speed = np.zeros((channels, 3))
        self.started = np.zeros(channels, dtype=bool)
        self.rotating = np.ones(channels, dtype=bool) if rotating is None else np.array(rotating, dtype=bool)

    def step(self, positions: FloatArray, rotations: FloatArray, valid: BoolArray) -> tuple[FloatArray, FloatArray]:
        """Filter one frame; channels not ``valid`` pass through and do not disturb the state."""
        return _one_euro_step(
            kernel_input(positions, np.float64),
            kernel_input(rotations, np.float64),
            kernel_input(valid, np.bool_),
            self.settings,
            (self.position, self.position_speed, self.rotation, self.rotation_speed, self.started, self.rotating),
        )


@kernel
def _smoothing(cutoff_hz: float, dt: float) -> float:
    """The exponential smoothing factor of a first-order low-pass at ``cutoff_hz``, sampled every ``dt``."""
    tau = 1.0 / (2.0 * math.pi * cutoff_hz)
    return 1.0 / (1.0 + tau / dt)


@kernel
def _one_euro_step(
    positions: FloatArray,
    rotations: FloatArray,
    valid: BoolArray,
    settings: tuple[float, float, float, float],
    state: tuple[FloatArray, FloatArray, FloatArray, FloatArray, BoolArray, BoolArray],
) -> tuple[FloatArray, FloatArray]:
    """``OneEuro.step`` on the filter's state arrays, updated in place: a channel's first valid
    frame starts it; later ones move each position, and each rotation along the geodesic (a
    share of the rotation vector to the new one), by the share the speed-dependent cutoff gives."""
    dt, min_cutoff_hz, beta, d_cutoff_hz = settings
    position, position_speed, rotation, rotation_speed, started, rotating = state
    d_alpha = _smoothing(d_cutoff_hz, dt)
    out_positions = positions.copy()
    out_rotations = rotations.copy()
    previous = np.empty(4)
    inverse = np.empty(4)
    new = np.empty(4)
    turn = np.empty(4)
    step = np.empty(3)
    for n in range(valid.size):
        if not valid[n]:
            continue
        if not started[n]:  # element by element: numba compiles an array assignment in seconds
            for c in range(3):
                position[n, c] = positions[n, c]
                position_speed[n, c] = 0.0
                rotation_speed[n, c] = 0.0
            for c in range(4):
                rotation[n, c] = rotations[n, c]
            started[n] = True
            continue
        speed = 0.0
        for c in range(3):
            position_speed[n, c] += d_alpha * ((positions[n, c] - position[n, c]) / dt - position_speed[n, c])
            speed += position_speed[n, c] ** 2
        alpha = _smoothing(min_cutoff_hz + beta * math.sqrt(speed), dt)
        for c in range(3):
            position[n, c] += alpha * (positions[n, c] - position[n, c])
            out_positions[n, c] = position[n, c]
        if not rotating[n]:
            continue
        for c in range(4):
            previous[c] = rotation[n, c]
            new[c] = rotations[n, c]
        normalise(previous)
        normalise(new)
        for c in range(3):
            inverse[c] = -previous[c]
        inverse[3] = previous[3]
        compose(inverse, new, turn)
        rotation_vector(turn, step)
        speed = 0.0
        for c in range(3):
            rotation_speed[n, c] += d_alpha * (step[c] / dt - rotation_speed[n, c])
            speed += rotation_speed[n, c] ** 2
        alpha = _smoothing(min_cutoff_hz + beta * math.sqrt(speed), dt)
        for c in range(3):
            step[c] *= alpha
        quaternion_of_vector(step, turn)
        compose(previous, turn, rotation[n])
        for c in range(4):
            out_rotations[n, c] = rotation[n, c]
    return out_positions, out_rotations


def _runs(valid: BoolArray) -> list[tuple[int, int]]:
    padded = np.concatenate([[False], valid, [False]]).astype(np.int8)
    edges = np.diff(padded)
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(), strict=True))


def butterworth_positions(
    positions: FloatArray, valid: BoolArray, rate_hz: float, cutoff_hz: float = 6.0, order: int = 2
) -> FloatArray:
    """Zero-phase low-pass of (T, N, 3) positions, each valid run on its own (cutoff corrected for two passes).

    Runs too short for the filter's padding are left as they are.
    """
    sos = butter(order, cutoff_hz / _TWO_PASS_CORRECTION, btype="low", fs=rate_hz, output="sos")
    padding = 3 * (2 * len(sos) + 1)
    out = positions.copy()
    for channel in range(valid.shape[1]):
        for start, end in _runs(valid[:, channel]):
            if end - start > padding:
                out[start:end, channel] = sosfiltfilt(sos, positions[start:end, channel], axis=0)
    return out


def butterworth_rotations(
    rotations: FloatArray, valid: BoolArray, rate_hz: float, cutoff_hz: float = 6.0, order: int = 2
) -> FloatArray:
    """Zero-phase low-pass of (T, N, 4) rotations in tangent space about a smooth reference path."""
    sos = butter(order, cutoff_hz / _TWO_PASS_CORRECTION, btype="low", fs=rate_hz, output="sos")
    padding = 3 * (2 * len(sos) + 1)
    out = rotations.copy()
    for channel in range(valid.shape[1]):
        for start, end in _runs(valid[:, channel]):
            if end - start <= padding:
                continue
            path = continuous_signs(rotations[start:end, channel][:, None, :])[:, 0]
            reference = sosfiltfilt(sos, path, axis=0)
            reference /= np.linalg.norm(reference, axis=1, keepdims=True)
            frame = Rotation.from_quat(reference)
            residual = (frame.inv() * Rotation.from_quat(path)).as_rotvec()
            smooth = sosfiltfilt(sos, residual, axis=0)
            out[start:end, channel] = (frame * Rotation.from_rotvec(smooth)).as_quat()
    return out

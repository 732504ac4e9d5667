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
from capd.processing.rotations import continuous_signs

_TWO_PASS_CORRECTION = 0.8022  # Winter: (2^(1/2) - 1)^(1/4) for a 2nd-order filter run twice


def _smoothing(cutoff_hz: FloatArray | float, dt: float) -> FloatArray:
    tau = 1.0 / (2.0 * math.pi * np.asarray(cutoff_hz))
    result: FloatArray = 1.0 / (1.0 + tau / dt)
    return result


def _norms(vectors: FloatArray) -> FloatArray:
    result: FloatArray = np.sqrt(np.einsum("ij,ij->i", vectors, vectors))
    return result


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
        self.dt = 1.0 / rate_hz
        self.min_cutoff_hz = min_cutoff_hz
        self.beta = beta
        self.d_alpha = _smoothing(d_cutoff_hz, self.dt)
        self.position = np.zeros((channels, 3))
        self.position_speed = np.zeros((channels, 3))
        self.rotation = np.tile([0.0, 0.0, 0.0, 1.0], (channels, 1))
        self.rotation_speed = np.zeros((channels, 3))
        self.started = np.zeros(channels, dtype=bool)
        self.rotating = np.ones(channels, dtype=bool) if rotating is None else rotating
        self.any_rotating = bool(self.rotating.any())

    def step(self, positions: FloatArray, rotations: FloatArray, valid: BoolArray) -> tuple[FloatArray, FloatArray]:
        """Filter one frame; channels not ``valid`` pass through and do not disturb the state."""
        fresh = valid & ~self.started
        if fresh.any():
            self.position[fresh] = positions[fresh]
            self.rotation[fresh] = rotations[fresh]
            self.position_speed[fresh] = 0.0
            self.rotation_speed[fresh] = 0.0
            self.started |= valid
        running = (valid & ~fresh)[:, None]
        speed = (positions - self.position) / self.dt
        self.position_speed = np.where(
            running, self.position_speed + self.d_alpha * (speed - self.position_speed), self.position_speed
        )
        alpha = _smoothing(self.min_cutoff_hz + self.beta * _norms(self.position_speed), self.dt)
        self.position = np.where(running, self.position + alpha[:, None] * (positions - self.position), self.position)
        out_positions = np.where(valid[:, None], self.position, positions)
        if not self.any_rotating:
            return out_positions, rotations
        self._step_rotations(rotations, running[:, 0] & self.rotating)
        out_rotations = np.where((valid & self.rotating)[:, None], self.rotation, rotations)
        return out_positions, out_rotations

    def _step_rotations(self, rotations: FloatArray, running: BoolArray) -> None:
        previous = Rotation.from_quat(self.rotation)
        step = (previous.inv() * Rotation.from_quat(rotations)).as_rotvec()
        self.rotation_speed = np.where(
            running[:, None],
            self.rotation_speed + self.d_alpha * (step / self.dt - self.rotation_speed),
            self.rotation_speed,
        )
        alpha = _smoothing(self.min_cutoff_hz + self.beta * _norms(self.rotation_speed), self.dt)
        moved = (previous * Rotation.from_rotvec(step * alpha[:, None])).as_quat()
        self.rotation = np.where(running[:, None], moved, self.rotation)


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

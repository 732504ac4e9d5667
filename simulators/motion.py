"""Smooth, believable sensor motion for simulated trackers: true poses as functions of time; no I/O.

Each sensor rides on a body part of a performer standing about 0.6 m in front of the source,
swaying, breathing and gesturing with a few incommensurate sinusoids, so the motion never
repeats exactly and is continuous in position and orientation. ``true_poses`` gives the same
numbers for many sensors and times in one array pass (a Liberty's sixteen sensors over a
batch of cycles), ``true_pose`` one at a time for the simulators that report per record. Poses are in capd's internal
conventions (metres, Z up, scalar-last quaternions); simulators convert them to the unit's
units and axes with the same code paths the drivers invert.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from capd import quat
from capd.frame import FloatArray

# Rest placement of the first sensors: hips, head, left hand, right hand (metres, Z up).
_BODY_PLACES: tuple[tuple[float, float, float], ...] = (
    (0.60, 0.00, 0.00),
    (0.60, 0.00, 0.55),
    (0.55, 0.30, 0.20),
    (0.55, -0.30, 0.20),
)


@dataclass(frozen=True, slots=True)
class Pose:
    position: tuple[float, float, float]
    orientation: quat.Quaternion


def _rest_place(sensor: int) -> tuple[float, float, float]:
    if sensor <= len(_BODY_PLACES):
        return _BODY_PLACES[sensor - 1]
    angle = 2.0 * math.pi * sensor / 16.0
    return (0.6 + 0.25 * math.cos(angle), 0.25 * math.sin(angle), 0.1 * (sensor % 5) - 0.2)


def true_pose(sensor: int, t_s: float) -> Pose:
    """Where sensor ``sensor`` (1-based) is at ``t_s`` seconds, as the simulated unit reports it."""
    x0, y0, z0 = _rest_place(sensor)
    phase = 0.7 * sensor
    sway = 0.04 * math.sin(2 * math.pi * 0.31 * t_s + phase)
    breathe = 0.01 * math.sin(2 * math.pi * 0.23 * t_s)
    gesture = 0.08 * math.sin(2 * math.pi * (0.5 + 0.07 * sensor) * t_s + 2 * phase) if sensor > 2 else 0.0
    position = (
        x0 + 0.5 * sway + 0.5 * gesture,
        y0 + sway,
        z0 + breathe + gesture,
    )
    azimuth = 30.0 * math.sin(2 * math.pi * 0.17 * t_s + phase)
    elevation = 12.0 * math.sin(2 * math.pi * 0.41 * t_s + 0.5 * phase)
    roll = 20.0 * math.sin(2 * math.pi * 0.29 * t_s + 1.3 * phase)
    return Pose(position, quat.from_zyx_degrees(azimuth, elevation, roll))


def true_poses(sensors: Sequence[int], t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``true_pose`` of every sensor in ``sensors`` at every time in ``t_s`` (seconds) at once:
    positions (len(t_s), len(sensors), 3) and quaternions (..., 4), the same numbers, computed
    in the same order (numpy's sin and cos are the C library's)."""
    sensor = np.asarray(sensors, dtype=np.float64)
    x0, y0, z0 = np.array([_rest_place(k) for k in sensors]).T
    phase = 0.7 * sensor
    t = np.asarray(t_s, dtype=np.float64)[:, None]
    sway = 0.04 * np.sin(2 * math.pi * 0.31 * t + phase)
    breathe = 0.01 * np.sin(2 * math.pi * 0.23 * t)
    gesture = np.where(sensor > 2, 0.08 * np.sin(2 * math.pi * (0.5 + 0.07 * sensor) * t + 2 * phase), 0.0)
    positions = np.stack([x0 + 0.5 * sway + 0.5 * gesture, y0 + sway, z0 + breathe + gesture], axis=-1)
    azimuth = 30.0 * np.sin(2 * math.pi * 0.17 * t + phase)
    elevation = 12.0 * np.sin(2 * math.pi * 0.41 * t + 0.5 * phase)
    roll = 20.0 * np.sin(2 * math.pi * 0.29 * t + 1.3 * phase)
    return positions, quat.zyx_degrees_quaternions(azimuth, elevation, roll)

"""Small scalar-last quaternion helpers for per-sample work at device boundaries; not a math library.

Per-record conversions in drivers and simulators run thousands of times a second on one
quaternion at a time, where scipy's ``Rotation`` costs more in construction than the arithmetic.
Whole-array work belongs to scipy.spatial.transform.Rotation.
"""

from __future__ import annotations

import math

Quaternion = tuple[float, float, float, float]  # (x, y, z, w)


def multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    """The Hamilton product ``a * b`` (apply ``b`` first, then ``a``)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def about_axis(axis: str, angle_rad: float) -> Quaternion:
    """The rotation by ``angle_rad`` about ``"x"``, ``"y"`` or ``"z"``."""
    half = angle_rad / 2.0
    s, c = math.sin(half), math.cos(half)
    return {"x": (s, 0.0, 0.0, c), "y": (0.0, s, 0.0, c), "z": (0.0, 0.0, s, c)}[axis]


def from_zyx_degrees(azimuth: float, elevation: float, roll: float) -> Quaternion:
    """Azimuth about Z, then elevation about the new Y, then roll about the new X (intrinsic)."""
    return multiply(
        multiply(about_axis("z", math.radians(azimuth)), about_axis("y", math.radians(elevation))),
        about_axis("x", math.radians(roll)),
    )


def to_zyx_degrees(q: Quaternion) -> tuple[float, float, float]:
    """The inverse of ``from_zyx_degrees``: (azimuth, elevation, roll) in degrees."""
    x, y, z, w = q
    azimuth = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    elevation = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    return math.degrees(azimuth), math.degrees(elevation), math.degrees(roll)


def normalized(q: Quaternion) -> Quaternion:
    norm = math.sqrt(sum(v * v for v in q))
    if norm == 0.0:
        raise ValueError("a zero quaternion has no rotation")
    x, y, z, w = (v / norm for v in q)
    return (x, y, z, w)


def flip_y_z(q: Quaternion) -> Quaternion:
    """Re-express a rotation in axes turned 180° about X (Z-down device frames to Z-up).

    Conjugating by that half-turn negates the rotation axis's Y and Z components."""
    x, y, z, w = q
    return (x, -y, -z, w)


def angle_between_degrees(a: Quaternion, b: Quaternion) -> float:
    """The angle of the rotation taking ``a`` to ``b``, in degrees (sign-insensitive)."""
    dot = abs(sum(p * q for p, q in zip(a, b, strict=True)))
    return math.degrees(2.0 * math.acos(min(1.0, dot)))

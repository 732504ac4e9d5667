"""Small scalar-last quaternion helpers, per sample and element-wise over arrays; not a math library.

Per-record conversions in drivers and simulators run thousands of times a second on one
quaternion at a time, where scipy's ``Rotation`` costs more in construction than the arithmetic.
The array helpers at the end (products, rotation of vectors, inverses, normalising) serve
forward kinematics and the live angles over every joint and frame at once, written out
component by component, where scipy's products cost about a microsecond each. Other
whole-array work belongs to scipy.spatial.transform.Rotation.
"""

from __future__ import annotations

import math

import numpy as np

from capd.frame import FloatArray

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
    x, y, z, w = q
    norm = math.sqrt(x * x + y * y + z * z + w * w)  # written out: drivers call this per record
    if norm == 0.0:
        raise ValueError("a zero quaternion has no rotation")
    return (x / norm, y / norm, z / norm, w / norm)


def flip_y_z(q: Quaternion) -> Quaternion:
    """Re-express a rotation in axes turned 180° about X (Z-down device frames to Z-up).

    Conjugating by that half-turn negates the rotation axis's Y and Z components."""
    x, y, z, w = q
    return (x, -y, -z, w)


def angle_between_degrees(a: Quaternion, b: Quaternion) -> float:
    """The angle of the rotation taking ``a`` to ``b``, in degrees (sign-insensitive)."""
    dot = abs(sum(p * q for p, q in zip(a, b, strict=True)))
    return math.degrees(2.0 * math.acos(min(1.0, dot)))


def to_matrix(q: Quaternion) -> tuple[float, ...]:
    """The rotation matrix of ``q``, row by row (nine numbers)."""
    x, y, z, w = q
    return (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip


def from_matrix(m: tuple[float, ...]) -> Quaternion:
    """The inverse of ``to_matrix`` (Shepperd's method), not normalised."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    trace = m00 + m11 + m22
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        return ((m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s)
    if m00 >= m11 and m00 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 1e-12))
        return (0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s)
    if m11 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m11 - m00 - m22, 1e-12))
        return ((m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s)
    s = 2.0 * math.sqrt(max(1.0 + m22 - m00 - m11, 1e-12))
    return ((m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s)


def quaternion_products(p: FloatArray, q: FloatArray) -> FloatArray:
    """Hamilton products p·q of (..., 4) scalar-last quaternions (q first, then p), element by element."""
    px, py, pz, pw = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qx, qy, qz, qw = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    result = np.empty(np.broadcast_shapes(p.shape, q.shape))
    result[..., 0] = pw * qx + px * qw + py * qz - pz * qy
    result[..., 1] = pw * qy - px * qz + py * qw + pz * qx
    result[..., 2] = pw * qz + px * qy - py * qx + pz * qw
    result[..., 3] = pw * qw - px * qx - py * qy - pz * qz
    return result


def rotated(q: FloatArray, v: FloatArray) -> FloatArray:
    """(..., 3) vectors ``v`` turned by (..., 4) unit quaternions ``q``: v + w·t + u × t, where
    t = 2 u × v (u the vector part, w the scalar), written out component by component."""
    ux, uy, uz, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    tx = 2.0 * (uy * vz - uz * vy)
    ty = 2.0 * (uz * vx - ux * vz)
    tz = 2.0 * (ux * vy - uy * vx)
    result = np.empty((*np.broadcast_shapes(q.shape[:-1], v.shape[:-1]), 3))
    result[..., 0] = vx + w * tx + uy * tz - uz * ty
    result[..., 1] = vy + w * ty + uz * tx - ux * tz
    result[..., 2] = vz + w * tz + ux * ty - uy * tx
    return result


def inverted(q: FloatArray) -> FloatArray:
    """The inverses of (..., 4) unit quaternions (their conjugates)."""
    result = np.array(q, dtype=np.float64, copy=True)
    result[..., :3] *= -1.0
    return result


def normalised(q: FloatArray) -> FloatArray:
    """(..., 4) quaternions scaled to unit length (a zero quaternion, no rotation, becomes NaN)."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    norm = np.sqrt(x * x + y * y + z * z + w * w)  # written out: a sum over an axis of 4 is slow
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.asarray(q / norm[..., None])


def zyx_degrees_quaternions(azimuth: FloatArray, elevation: FloatArray, roll: FloatArray) -> FloatArray:
    """``from_zyx_degrees`` element by element: (..., 4) quaternions from arrays of angles, the
    same numbers (its two products with their zero terms left out, which can change no more
    than the sign of a zero component)."""
    half = [np.asarray(a) * (math.pi / 180.0) / 2.0 for a in (azimuth, elevation, roll)]  # as math.radians
    sz, sy, sx = (np.sin(h) for h in half)
    cz, cy, cx = (np.cos(h) for h in half)
    x, y, z, w = -sz * sy, cz * sy, sz * cy, cz * cy  # about Z, then about the new Y
    return np.stack([w * sx + x * cx, y * cx + z * sx, -(y * sx) + z * cx, w * cx - x * sx], axis=-1)


def zyx_degrees(q: FloatArray) -> FloatArray:
    """``to_zyx_degrees`` element by element: (..., 3) azimuth, elevation, roll of (..., 4)
    quaternions. numpy's arcsin and arctan2 may differ from the C library's in the last bit."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    azimuth = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    elevation = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    degrees: FloatArray = np.stack([azimuth, elevation, roll], axis=-1) * (180.0 / math.pi)  # as math.degrees
    return degrees


def matrices(q: FloatArray) -> FloatArray:
    """``to_matrix`` element by element: (..., 9) rotation matrices, row by row, of (..., 4) quaternions."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip
    return np.stack(rows, axis=-1)

"""A skeleton's hierarchy with rest offsets, and forward kinematics over whole takes; no file formats.

BVH and ASF/AMC motions become takes through this one model: joints in parent-before-child order,
each with a rest offset from its parent (metres, capd's Z-up axes, in the parent's frame), an
optional end site, and whether its translation is animated (BVH position channels, which replace
the offset) or fixed (the offset). Rotations are scalar-last quaternions, local to the parent.

Forward kinematics walks the joints once and, per joint, works on every frame at a time with
the quaternion products and rotations below (numpy over the frames): scipy's ``Rotation``
products cost about a microsecond each, half of a long BVH conversion (``bench/convert.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from capd.frame import FloatArray

Vector = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class SkeletonJoint:
    """One joint: its parent's index (-1 for a root), rest offset and end site, in metres."""

    name: str
    parent: int
    offset: Vector
    end_site: Vector | None = None
    translates: bool = False


@dataclass(frozen=True)
class Skeleton:
    """Joints in an order where every parent comes before its children."""

    joints: tuple[SkeletonJoint, ...]

    def __post_init__(self) -> None:
        for index, joint in enumerate(self.joints):
            if not -1 <= joint.parent < index:
                raise ValueError(f"joint {joint.name!r}: parent {joint.parent} does not come before it")

    def __len__(self) -> int:
        return len(self.joints)

    @property
    def names(self) -> list[str]:
        return [joint.name for joint in self.joints]

    def children(self, index: int) -> list[int]:
        return [i for i, joint in enumerate(self.joints) if joint.parent == index]

    def forward(self, local_rotations: FloatArray, translations: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Global positions (T, J, 3) and rotations (T, J, 4) from local rotations and translations.

        ``translations`` (T, J, 3) is each joint's position in its parent's frame (the offset, or
        the animated translation of a joint that translates); a root's is its global position.
        Local rotations need not be of unit length (they are normalised, as scipy's are).
        """
        frames, count = local_rotations.shape[:2]
        positions = np.zeros((frames, count, 3))
        local = normalised(local_rotations)
        rotations = local.copy()  # a root's global rotation is its local one
        for index, joint in enumerate(self.joints):
            if joint.parent < 0:
                positions[:, index] = translations[:, index]
            else:
                parent = rotations[:, joint.parent]
                quaternion_products(parent, local[:, index], out=rotations[:, index])
                positions[:, index] = positions[:, joint.parent] + rotated(parent, translations[:, index])
        return positions, rotations

    def local_translations(self, positions: FloatArray, global_rotations: FloatArray) -> FloatArray:
        """The inverse of ``forward`` for translations: each joint's position in its parent's frame."""
        result = np.array(positions, dtype=np.float64, copy=True)
        for index, joint in enumerate(self.joints):
            if joint.parent >= 0:
                parent = inverted(normalised(global_rotations[:, joint.parent]))
                result[:, index] = rotated(parent, positions[:, index] - positions[:, joint.parent])
        return result

    def end_site_positions(self, positions: FloatArray, global_rotations: FloatArray) -> dict[str, FloatArray]:
        """(T, 3) global position of each joint's end site, by joint name."""
        sites: dict[str, FloatArray] = {}
        for index, joint in enumerate(self.joints):
            if joint.end_site is not None:
                site = np.broadcast_to(np.asarray(joint.end_site, dtype=np.float64), positions[:, index].shape)
                sites[joint.name] = positions[:, index] + rotated(normalised(global_rotations[:, index]), site)
        return sites

    def to_json(self) -> list[dict[str, Any]]:
        return [
            {
                "name": joint.name,
                "parent": joint.parent,
                "offset": list(joint.offset),
                "end_site": None if joint.end_site is None else list(joint.end_site),
                "translates": joint.translates,
            }
            for joint in self.joints
        ]

    @classmethod
    def from_json(cls, items: Sequence[dict[str, Any]]) -> Skeleton:
        """The inverse of ``to_json``; KeyError/ValueError/TypeError on a malformed list."""
        joints = []
        for item in items:
            end_site = item["end_site"]
            joints.append(
                SkeletonJoint(
                    name=str(item["name"]),
                    parent=int(item["parent"]),
                    offset=_vector(item["offset"]),
                    end_site=None if end_site is None else _vector(end_site),
                    translates=bool(item["translates"]),
                )
            )
        return cls(tuple(joints))


def _vector(values: Sequence[Any]) -> Vector:
    x, y, z = (float(v) for v in values)
    return (x, y, z)


def quaternion_products(p: FloatArray, q: FloatArray, out: FloatArray | None = None) -> FloatArray:
    """Hamilton products p·q of (..., 4) scalar-last quaternions (q first, then p), element by
    element, into ``out`` when given (a view of a larger array, overlapping neither p nor q)."""
    px, py, pz, pw = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qx, qy, qz, qw = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    result = np.empty(np.broadcast_shapes(p.shape, q.shape)) if out is None else out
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

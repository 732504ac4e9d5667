"""A skeleton's hierarchy with rest offsets, and forward kinematics over whole takes; no file formats.

BVH and ASF/AMC motions become takes through this one model: joints in parent-before-child order,
each with a rest offset from its parent (metres, capd's Z-up axes, in the parent's frame), an
optional end site, and whether its translation is animated (BVH position channels, which replace
the offset) or fixed (the offset). Rotations are scalar-last quaternions, local to the parent.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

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
        """
        frames, count = local_rotations.shape[:2]
        positions = np.zeros((frames, count, 3))
        rotations = np.zeros((frames, count, 4))
        globals_: list[Rotation] = []
        for index, joint in enumerate(self.joints):
            local = Rotation.from_quat(local_rotations[:, index])
            if joint.parent < 0:
                rotation = local
                positions[:, index] = translations[:, index]
            else:
                parent = globals_[joint.parent]
                rotation = parent * local
                positions[:, index] = positions[:, joint.parent] + parent.apply(translations[:, index])
            globals_.append(rotation)
            rotations[:, index] = rotation.as_quat()
        return positions, rotations

    def local_translations(self, positions: FloatArray, global_rotations: FloatArray) -> FloatArray:
        """The inverse of ``forward`` for translations: each joint's position in its parent's frame."""
        result = np.array(positions, dtype=np.float64, copy=True)
        for index, joint in enumerate(self.joints):
            if joint.parent >= 0:
                parent = Rotation.from_quat(global_rotations[:, joint.parent])
                result[:, index] = parent.inv().apply(positions[:, index] - positions[:, joint.parent])
        return result

    def end_site_positions(self, positions: FloatArray, global_rotations: FloatArray) -> dict[str, FloatArray]:
        """(T, 3) global position of each joint's end site, by joint name."""
        sites: dict[str, FloatArray] = {}
        for index, joint in enumerate(self.joints):
            if joint.end_site is not None:
                rotation = Rotation.from_quat(global_rotations[:, index])
                sites[joint.name] = positions[:, index] + rotation.apply(np.asarray(joint.end_site))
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

"""A skeleton's hierarchy with rest offsets, and forward kinematics over whole takes; no file formats.

BVH and ASF/AMC motions become takes through this one model: joints in parent-before-child order,
each with a rest offset from its parent (metres, capd's Z-up axes, in the parent's frame), an
optional end site, and whether its translation is animated (BVH position channels, which replace
the offset) or fixed (the offset). Rotations are scalar-last quaternions, local to the parent.

Forward kinematics walks the skeleton level by level and works on every joint of a level and
every frame at a time with ``capd.quat``'s array products and rotations (numpy): scipy's
``Rotation`` products cost about a microsecond each, half of a long BVH conversion
(``bench/convert.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from capd.frame import FloatArray
from capd.quat import inverted, normalised, quaternion_products, rotated

Vector = tuple[float, float, float]
Index = slice | list[int]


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

    @cached_property
    def levels(self) -> list[tuple[Index, Index]]:
        """The joints below the roots, level by level: (joints, their parents) at each depth, as
        slices where they are consecutive (a view, where a list of indices copies)."""
        depth = [0] * len(self.joints)
        found: list[tuple[list[int], list[int]]] = []
        for index, joint in enumerate(self.joints):
            if joint.parent >= 0:
                depth[index] = depth[joint.parent] + 1
                while len(found) < depth[index]:
                    found.append(([], []))
                found[depth[index] - 1][0].append(index)
                found[depth[index] - 1][1].append(joint.parent)
        return [(_as_index(joints), _as_index(parents)) for joints, parents in found]

    def forward(self, local_rotations: FloatArray, translations: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Global positions (T, J, 3) and rotations (T, J, 4) from local rotations and translations.

        ``translations`` (T, J, 3) is each joint's position in its parent's frame (the offset, or
        the animated translation of a joint that translates); a root's is its global position.
        Local rotations need not be of unit length (they are normalised, as scipy's are). Every
        joint of one depth is computed at once, from its parents' results.
        """
        local = normalised(local_rotations)
        rotations = local.copy()  # a root's global rotation is its local one
        positions = np.array(translations, dtype=np.float64, copy=True)  # and its position its translation
        for joints, parents in self.levels:
            parent = rotations[:, parents]
            rotations[:, joints] = quaternion_products(parent, local[:, joints])
            positions[:, joints] = positions[:, parents] + rotated(parent, translations[:, joints])
        return positions, rotations

    def local_translations(self, positions: FloatArray, global_rotations: FloatArray) -> FloatArray:
        """The inverse of ``forward`` for translations: each joint's position in its parent's frame."""
        result = np.array(positions, dtype=np.float64, copy=True)
        children = [i for i, joint in enumerate(self.joints) if joint.parent >= 0]
        if children:
            parents = [self.joints[i].parent for i in children]
            inverse = inverted(normalised(global_rotations[:, parents]))
            result[:, children] = rotated(inverse, positions[:, children] - positions[:, parents])
        return result

    def end_site_positions(self, positions: FloatArray, global_rotations: FloatArray) -> dict[str, FloatArray]:
        """(T, 3) global position of each joint's end site, by joint name."""
        ends = [i for i, joint in enumerate(self.joints) if joint.end_site is not None]
        sites = np.asarray([self.joints[i].end_site for i in ends], dtype=np.float64).reshape(len(ends), 3)
        moved = positions[:, ends] + rotated(normalised(global_rotations[:, ends]), sites)
        return {self.joints[i].name: moved[:, k] for k, i in enumerate(ends)}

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


def _as_index(indices: list[int]) -> Index:
    consecutive = indices == list(range(indices[0], indices[0] + len(indices)))
    return slice(indices[0], indices[-1] + 1) if consecutive else indices


def _vector(values: Sequence[Any]) -> Vector:
    x, y, z = (float(v) for v in values)
    return (x, y, z)

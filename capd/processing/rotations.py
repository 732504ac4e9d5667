"""Joint rotations planned per skeleton (which joints fit, swing or follow), Euler and sign helpers; no SDF.

Arrays over (T, J): quaternions scalar-last, rotation matrices (T, J, 3, 3). The numerics are
compiled loops over frames in ``capd.processing.rotation_kernels`` (a live frame is T = 1 of the
same code); this module turns a skeleton's tree into their index arrays once, and gives the
loops typed entry points with defaults. Euler angles are intrinsic (scipy's uppercase
sequences), unwrapped over time, and quaternion signs are kept continuous (q and −q are the
same rotation; filters and slerp need neighbours on one hemisphere).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from capd.frame import BoolArray, FloatArray
from capd.processing import rotation_kernels
from capd.processing.rotation_kernels import FOLLOW, KABSCH, MIN_LENGTH_M, SWING, IndexArray, SolverPlan

__all__ = ["IndexArray", "RotationSolver", "continuous_signs", "euler_axes", "euler_from_matrices", "kernel_input"]

Scalar = TypeVar("Scalar", bound=np.generic)

_MIN_SPREAD = 0.05  # children closer than this to one line (share of the largest spread) count as one


def kernel_input(array: npt.ArrayLike, dtype: type[Scalar]) -> npt.NDArray[Scalar]:
    """``array`` as the kernels are compiled for it: C-contiguous and writeable (numba would
    compile every kernel anew, for seconds, on the first read-only or strided array)."""
    result: npt.NDArray[Scalar] = np.require(array, dtype, ("C", "W"))
    return result


class RotationSolver:
    """Global segment rotations of a skeleton's joints from joint positions, planned once.

    ``parents`` in parent-before-child order; ``rest`` (J, 3) each joint's offset from its parent
    at rest (in the parent's frame); only ``counted`` joints count as children (joints no input
    observes do not steer their parents). A joint whose counted children span more than a line
    gets the rotation that best turns their rest offsets onto their current offsets (Kabsch on
    the offset vectors); one with a single child (or children in a line) its parent's rotation
    followed by the smallest swing that points the child right (twist about a bone is not
    observable from positions); one without children, or not observed itself, its parent's.
    """

    def __init__(self, parents: Sequence[int], rest: FloatArray, counted: BoolArray) -> None:
        joints = len(parents)
        self.parents = np.asarray(parents, dtype=np.intp)
        children: list[list[int]] = [[] for _ in range(joints)]
        for child, parent in enumerate(parents):
            if parent >= 0 and counted[child]:
                children[parent].append(child)
        self.kind = np.full(joints, FOLLOW, dtype=np.intp)
        self.swing_child = np.full(joints, -1, dtype=np.intp)
        self.swing_rest = np.zeros((joints, 3))
        fitted: list[list[int]] = [[] for _ in range(joints)]
        for joint, kids in enumerate(children):
            if not counted[joint] or not kids:
                continue  # unobserved: it has no position to turn about, so it follows its parent
            spread = np.linalg.svd(rest[kids], compute_uv=False) if len(kids) > 1 else np.zeros(3)
            if len(kids) > 1 and spread[1] > _MIN_SPREAD * spread[0]:
                self.kind[joint] = KABSCH
                fitted[joint] = kids
            else:
                self.kind[joint] = SWING
                child = kids[0]
                self.swing_child[joint] = child
                self.swing_rest[joint] = rest[child] / max(float(np.linalg.norm(rest[child])), MIN_LENGTH_M)
        kabsch_child = np.asarray([c for kids in fitted for c in kids], dtype=np.intp)
        self.plan = SolverPlan(
            self.parents,
            self.kind,
            self.swing_child,
            self.swing_rest,
            np.cumsum([0] + [len(kids) for kids in fitted], dtype=np.intp),
            kabsch_child,
            np.ascontiguousarray(rest[kabsch_child].reshape(-1, 3), dtype=np.float64),
        )
        self._no_known = np.empty((0, joints, 3, 3))
        self._no_known_valid = np.zeros((0, joints), dtype=bool)

    def solve(
        self,
        positions: FloatArray,
        valid: BoolArray,
        known: FloatArray | None = None,
        known_valid: BoolArray | None = None,
    ) -> tuple[FloatArray, BoolArray]:
        """(T, J, 3, 3) global rotations and validity; ``known`` rotations win where ``known_valid``."""
        if known is None or known_valid is None:
            known, known_valid = self._no_known, self._no_known_valid
        return rotation_kernels.solve_rotations(
            kernel_input(positions, np.float64),
            kernel_input(valid, np.bool_),
            kernel_input(known, np.float64),
            kernel_input(known_valid, np.bool_),
            self.plan,
        )


def continuous_signs(quaternions: FloatArray, previous: FloatArray | None = None) -> FloatArray:
    """``quaternions`` (T, J, 4) with signs flipped so each is within 90° of the one before it
    (the first of ``previous`` (J, 4), if given)."""
    result = np.array(quaternions, dtype=np.float64, order="C")
    last = result[0].copy() if previous is None else np.array(previous, dtype=np.float64, order="C")
    rotation_kernels.continue_signs(result, last)
    return result


@functools.lru_cache(maxsize=64)
def euler_axes(orders: tuple[str, ...]) -> IndexArray:
    """Per joint, the axes (i, j, k) of its intrinsic Euler order (J, 3): 0, 1, 2 for X, Y, Z."""
    return np.array([["XYZ".index(letter) for letter in order] for order in orders], dtype=np.intp).reshape(-1, 3)


def euler_from_matrices(
    matrices: FloatArray,
    valid: BoolArray,
    orders: Sequence[str],
    previous: FloatArray | None = None,
) -> FloatArray:
    """Intrinsic Euler angles (T, J, 3) in degrees of rotations (T, J, 3, 3) in each joint's order,
    unwrapped over time (NaN where invalid); ``previous`` (J, 3) is the last frame's output, so a
    live caller unwraps across calls. Near gimbal lock the third angle is 0, as scipy sets it."""
    start = np.full((valid.shape[1], 3), np.nan) if previous is None else np.array(previous, dtype=np.float64)
    return rotation_kernels.euler_series(
        kernel_input(matrices, np.float64),
        kernel_input(valid, np.bool_),
        euler_axes(tuple(orders)),
        start,
    )

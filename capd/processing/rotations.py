"""Joint rotations: segment frames from points or joint positions, local rotations, Euler angles.

Arrays over (T, J): quaternions scalar-last, rotation matrices (T, J, 3, 3). No SDF and no
frames here. Euler angles are intrinsic (scipy's uppercase sequences), unwrapped over time, and
quaternion signs are kept continuous (q and −q are the same rotation; filters and slerp need
neighbours on the same hemisphere).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import numpy as np
from scipy.spatial.transform import Rotation

from capd.frame import BoolArray, FloatArray
from capd.processing.rigid import kabsch

_MIN_LENGTH_M = 1e-9
_MIN_SPREAD = 0.05  # children closer than this to one line (share of the largest spread) count as one


def nearest_rotation(matrices: FloatArray) -> FloatArray:
    """The rotation matrices (..., 3, 3) nearest to ``matrices`` (polar decomposition)."""
    u, _, vt = np.linalg.svd(matrices)
    d = np.sign(np.linalg.det(u @ vt))
    u[..., :, 2] *= np.where(d == 0, 1.0, d)[..., None]
    result: FloatArray = u @ vt
    return result


def frames_from_points(origin: FloatArray, x: FloatArray, y: FloatArray, z: FloatArray) -> FloatArray:
    """Segment rotation matrices (..., 3, 3) whose columns point from ``origin`` to ``x``, ``y``, ``z``."""
    axes = np.stack([x - origin, y - origin, z - origin], axis=-1)
    lengths = np.linalg.norm(axes, axis=-2, keepdims=True)
    return nearest_rotation(axes / np.maximum(lengths, _MIN_LENGTH_M))


def align(a: FloatArray, b: FloatArray) -> FloatArray:
    """The smallest rotations (..., 3, 3) turning directions ``a`` onto ``b`` (..., 3)."""
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), _MIN_LENGTH_M)
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), _MIN_LENGTH_M)
    axis = np.cross(a, b)
    sine = np.linalg.norm(axis, axis=-1)
    cosine = np.sum(a * b, axis=-1)
    fallback = np.cross(a, np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
    axis = np.where((sine < 1e-12)[..., None], fallback, axis)
    axis = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), _MIN_LENGTH_M)
    angle = np.arctan2(sine, cosine)
    matrices: FloatArray = Rotation.from_rotvec((axis * angle[..., None]).reshape(-1, 3)).as_matrix()
    return matrices.reshape((*a.shape[:-1], 3, 3))


def rotations_from_positions(
    positions: FloatArray,
    valid: BoolArray,
    parents: Sequence[int],
    rest: FloatArray,
    *,
    known: FloatArray | None = None,
    known_valid: BoolArray | None = None,
    counted: BoolArray | None = None,
) -> tuple[FloatArray, BoolArray]:
    """Global rotation matrices (T, J, 3, 3) of joints from their and their children's positions.

    ``rest`` (J, 3) or (T, J, 3): each joint's offset from its parent in the parent's frame at
    rest. A joint whose children span more than a line gets the rotation that best turns their
    rest offsets onto their current offsets (Kabsch); one with a single child (or children in a
    line) gets its parent's rotation followed by the smallest swing that points the child right
    (the twist about the bone is not observable); a leaf gets its parent's rotation.
    ``known`` rotations (T, J, 3, 3) where ``known_valid`` are kept as given (segment frames,
    sensors). Only ``counted`` joints (default all) count as children: joints no input observes
    do not steer their parents. Joints are in parent-before-child order.
    """
    frames, joints = valid.shape
    rest_offsets = np.broadcast_to(rest, (frames, joints, 3))
    children: list[list[int]] = [[] for _ in range(joints)]
    for child, parent in enumerate(parents):
        if parent >= 0 and (counted is None or counted[child]):
            children[parent].append(child)
    result = np.broadcast_to(np.eye(3), (frames, joints, 3, 3)).copy()
    result_valid = np.zeros((frames, joints), dtype=bool)
    for joint in range(joints):
        parent = parents[joint]
        parent_rotation = result[:, parent] if parent >= 0 else np.broadcast_to(np.eye(3), (frames, 3, 3))
        parent_valid = result_valid[:, parent] if parent >= 0 else np.ones(frames, dtype=bool)
        kids = children[joint]
        if not kids:
            result[:, joint] = parent_rotation
            result_valid[:, joint] = parent_valid & valid[:, joint]
        else:
            rests = rest_offsets[:, kids]
            current = positions[:, kids] - positions[:, joint, None, :]
            here_valid = valid[:, joint] & valid[:, kids].all(axis=1)
            singular = np.linalg.svd(rests[0], compute_uv=False) if len(kids) > 1 else np.zeros(3)
            if len(kids) > 1 and singular[1] > _MIN_SPREAD * singular[0]:
                zero = np.zeros((frames, 1, 3))
                rotation, _ = kabsch(np.concatenate([zero, rests], 1), np.concatenate([zero, current], 1))
                result[:, joint] = rotation
                result_valid[:, joint] = here_valid
            else:
                pointed = np.einsum("tij,tj->ti", parent_rotation, rests[:, 0])
                result[:, joint] = align(pointed, current[:, 0]) @ parent_rotation
                result_valid[:, joint] = here_valid
        if known is not None and known_valid is not None:
            keep = known_valid[:, joint]
            result[keep, joint] = known[keep, joint]
            result_valid[:, joint] |= keep
    return result, result_valid


def local_rotations(
    global_matrices: FloatArray, valid: BoolArray, parents: Sequence[int]
) -> tuple[FloatArray, BoolArray]:
    """Each joint's rotation in its parent's frame, (T, J, 3, 3); the root's is its global one."""
    local = global_matrices.copy()
    local_valid = valid.copy()
    for joint, parent in enumerate(parents):
        if parent >= 0:
            local[:, joint] = np.swapaxes(global_matrices[:, parent], -1, -2) @ global_matrices[:, joint]
            local_valid[:, joint] &= valid[:, parent]
    return local, local_valid


def to_quaternions(matrices: FloatArray) -> FloatArray:
    """Scalar-last quaternions (..., 4) of rotation matrices (..., 3, 3)."""
    flat = Rotation.from_matrix(matrices.reshape(-1, 3, 3)).as_quat()
    result: FloatArray = flat.reshape((*matrices.shape[:-2], 4))
    return result


def continuous_signs(quaternions: FloatArray, previous: FloatArray | None = None) -> FloatArray:
    """``quaternions`` (T, J, 4) with signs flipped so each is within 90° of the one before it."""
    result = quaternions.copy()
    last = previous
    for t in range(len(result)):
        if last is not None:
            flip = np.sum(result[t] * last, axis=-1) < 0.0
            result[t, flip] *= -1.0
        last = result[t]
    return result


def euler_degrees(
    local_matrices: FloatArray,
    valid: BoolArray,
    orders: Sequence[str],
    previous: FloatArray | None = None,
) -> FloatArray:
    """Intrinsic Euler angles (T, J, 3) in each joint's order, unwrapped over time (NaN where invalid).

    ``previous`` (J, 3) is the last frame's output, so a live stage unwraps across calls.
    """
    frames, joints = valid.shape
    result = np.full((frames, joints, 3), np.nan)
    for joint, order in enumerate(orders):
        rotation = Rotation.from_matrix(local_matrices[:, joint])
        # At gimbal lock scipy's own choice of the third angle is kept, without a warning per frame.
        angles = rotation.as_euler(cast(Any, order), degrees=True, suppress_warnings=True)
        start = None if previous is None else previous[joint]
        result[:, joint] = _unwrap(angles, valid[:, joint], start)
    return result


def _unwrap(angles: FloatArray, valid: BoolArray, start: FloatArray | None) -> FloatArray:
    """Degrees (T, 3) made continuous across the valid frames (and from ``start``), NaN elsewhere."""
    out = np.full(angles.shape, np.nan)
    rows = np.flatnonzero(valid)
    if rows.size == 0:
        return out
    series = angles[rows]
    if start is not None and np.all(np.isfinite(start)):
        series = np.concatenate([start[None, :], series])
        out[rows] = np.degrees(np.unwrap(np.radians(series), axis=0))[1:]
    else:
        out[rows] = np.degrees(np.unwrap(np.radians(series), axis=0))
    return out


def apply_conventions(
    euler: FloatArray, signs: FloatArray, columns: Sequence[Sequence[int]], offsets: FloatArray
) -> FloatArray:
    """Reported angles: ``signs[j, k] * euler[..., j, columns[j][k]] + offsets[j, k]``."""
    index = np.asarray(columns, dtype=np.intp)
    picked = np.take_along_axis(euler, np.broadcast_to(index, euler.shape), axis=-1)
    result: FloatArray = picked * signs + offsets
    return result

"""Joint rotations (segment frames from points or joint positions, local rotations, Euler); no SDF.

Arrays over (T, J): quaternions scalar-last, rotation matrices (T, J, 3, 3). No SDF and no
frames here. Work is batched over joints (a ``RotationSolver`` plans it once per skeleton, level
by level of the tree) so that one live frame costs a few dozen array operations. Euler angles are
intrinsic (scipy's uppercase sequences), unwrapped over time, and quaternion signs are kept
continuous (q and −q are the same rotation; filters and slerp need neighbours on one hemisphere).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, cast

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from capd.frame import BoolArray, FloatArray

IndexArray = npt.NDArray[np.intp]

_MIN_LENGTH_M = 1e-9
_MIN_SPREAD = 0.05  # children closer than this to one line (share of the largest spread) count as one


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    result: FloatArray = np.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )
    return result


def _unit(v: FloatArray) -> FloatArray:
    result: FloatArray = v / np.maximum(np.sqrt(np.sum(v * v, axis=-1, keepdims=True)), _MIN_LENGTH_M)
    return result


def nearest_rotation(matrices: FloatArray) -> FloatArray:
    """The rotation matrices (..., 3, 3) nearest to ``matrices`` (polar decomposition)."""
    u, _, vt = np.linalg.svd(matrices)
    d = np.sign(np.linalg.det(u @ vt))
    u[..., :, 2] *= np.where(d == 0, 1.0, d)[..., None]
    result: FloatArray = u @ vt
    return result


def frames_from_points(origin: FloatArray, x: FloatArray, y: FloatArray, z: FloatArray) -> FloatArray:
    """Segment rotation matrices (..., 3, 3) whose columns point from ``origin`` to ``x``, ``y``, ``z``."""
    axes = np.stack([_unit(x - origin), _unit(y - origin), _unit(z - origin)], axis=-1)
    return nearest_rotation(axes)


def align(a: FloatArray, b: FloatArray) -> FloatArray:
    """The smallest rotations (..., 3, 3) turning directions ``a`` onto ``b`` (..., 3)."""
    return _swing(_unit(a), _unit(b))


def _swing(a: FloatArray, b: FloatArray) -> FloatArray:
    """``align`` for unit vectors: Rodrigues with k = a×b and c = a·b, R = I + [k]× + [k]×²/(1 + c),
    where [k]×² = k·kᵀ − |k|²·I; opposite directions turn 180° about an axis perpendicular to ``a``."""
    k = _cross(a, b)
    c = np.sum(a * b, axis=-1)[..., None, None]
    opposite = c < -1.0 + 1e-9
    if np.any(opposite):
        helper = np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
        perpendicular = _unit(_cross(a, helper))
        half_turn = 2.0 * perpendicular[..., :, None] * perpendicular[..., None, :] - np.eye(3)
        safe = np.where(opposite, 0.0, c)
        return np.where(opposite, half_turn, _rodrigues(k, safe))
    return _rodrigues(k, c)


def _rodrigues(k: FloatArray, c: FloatArray) -> FloatArray:
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(kx)
    skew = np.stack([zero, -kz, ky, kz, zero, -kx, -ky, kx, zero], -1).reshape((*k.shape[:-1], 3, 3))
    square = k[..., :, None] * k[..., None, :] - (1.0 - c * c) * np.eye(3)
    result: FloatArray = np.eye(3) + skew + square / (1.0 + c)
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
        multi: list[int] = []
        single: list[int] = []
        for joint, kids in enumerate(children):
            if not counted[joint]:
                continue  # unobserved: it has no position to turn about, so it follows its parent
            spread = np.linalg.svd(rest[kids], compute_uv=False) if len(kids) > 1 else np.zeros(3)
            if len(kids) > 1 and spread[1] > _MIN_SPREAD * spread[0]:
                multi.append(joint)
            elif kids:
                single.append(joint)
        widest = max((len(children[j]) for j in multi), default=1)
        self.multi = np.asarray(multi, dtype=np.intp)
        self.multi_children = np.zeros((len(multi), widest), dtype=np.intp)
        self.multi_mask = np.zeros((len(multi), widest), dtype=bool)
        for row, joint in enumerate(multi):
            self.multi_children[row, : len(children[joint])] = children[joint]
            self.multi_mask[row, : len(children[joint])] = True
        self.multi_rest = np.where(self.multi_mask[..., None], rest[self.multi_children], 0.0)
        self.rest = rest
        depth = np.zeros(joints, dtype=np.intp)
        for joint, parent in enumerate(parents):
            depth[joint] = depth[parent] + 1 if parent >= 0 else 0
        single_child = {j: children[j][0] for j in single}
        self.swing_all = np.asarray(
            [j for level in range(int(depth.max(initial=0)) + 1) for j in single if depth[j] == level], dtype=np.intp
        )
        self.swing_children_all = np.asarray([single_child[j] for j in self.swing_all], dtype=np.intp)
        world = np.where(self.parents >= 0, self.parents, joints)
        self.levels: list[tuple[IndexArray, IndexArray, slice, IndexArray, FloatArray, IndexArray, IndexArray]] = []
        first = 0
        for level in range(int(depth.max(initial=0)) + 1):
            at = [j for j in range(joints) if depth[j] == level]
            swing = [j for j in at if j in single_child]
            leaf = [j for j in at if j not in single_child and j not in multi]
            swing_children = np.asarray([single_child[j] for j in swing], dtype=np.intp)
            self.levels.append(
                (
                    np.asarray(at, dtype=np.intp),
                    np.asarray(swing, dtype=np.intp),
                    slice(first, first + len(swing)),  # this level's share of swing_all
                    world[np.asarray(swing, dtype=np.intp)],
                    _unit(rest[swing_children].reshape(-1, 3)),
                    np.asarray(leaf, dtype=np.intp),
                    world[np.asarray(leaf, dtype=np.intp)],
                )
            )
            first += len(swing)

    def solve(
        self,
        positions: FloatArray,
        valid: BoolArray,
        known: FloatArray | None = None,
        known_valid: BoolArray | None = None,
    ) -> tuple[FloatArray, BoolArray]:
        """(T, J, 3, 3) global rotations and validity; ``known`` rotations win where ``known_valid``."""
        frames, joints = valid.shape
        if known_valid is not None and not known_valid.any():
            known = known_valid = None
        result = np.empty((frames, joints + 1, 3, 3))  # the last slot is the world, parent of roots
        result[:] = np.eye(3)
        result_valid = np.zeros((frames, joints + 1), dtype=bool)
        result_valid[:, joints] = True
        if self.multi.size:
            current = positions[:, self.multi_children] - positions[:, self.multi, None, :]
            current = np.where(self.multi_mask[..., None], current, 0.0)
            covariance = np.einsum("jki,tjkl->tjil", self.multi_rest, current)
            u, _, vt = np.linalg.svd(covariance)
            d = np.sign(np.linalg.det(u @ vt))
            vt[..., 2, :] *= np.where(d == 0, 1.0, d)[..., None]
            result[:, self.multi] = np.swapaxes(u @ vt, -1, -2)
            kids_valid = np.all(valid[:, self.multi_children] | ~self.multi_mask, axis=-1)
            result_valid[:, self.multi] = valid[:, self.multi] & kids_valid
        toward = _unit(positions[:, self.swing_children_all] - positions[:, self.swing_all])
        result_valid[:, self.swing_all] = valid[:, self.swing_all] & valid[:, self.swing_children_all]
        for at, swing, share, swing_parent, swing_rest, leaf, leaf_parent in self.levels:
            if swing.size:
                parent_rotation = result[:, swing_parent]
                pointed = (parent_rotation @ swing_rest[..., None])[..., 0]
                result[:, swing] = _swing(pointed, toward[:, share]) @ parent_rotation
            if leaf.size:
                result[:, leaf] = result[:, leaf_parent]
                result_valid[:, leaf] = result_valid[:, leaf_parent] & valid[:, leaf]
            if known is not None and known_valid is not None:
                keep = known_valid[:, at]
                if keep.any():
                    result[:, at] = np.where(keep[..., None, None], known[:, at], result[:, at])
                    result_valid[:, at] |= keep
        return result[:, :joints], result_valid[:, :joints]


def local_rotations(
    global_quaternions: FloatArray, valid: BoolArray, references: Sequence[int]
) -> tuple[FloatArray, BoolArray]:
    """Each joint's rotation (T, J, 4) in its reference joint's frame (its parent, usually).

    A joint whose reference is -1 (the root) keeps its global rotation.
    """
    reference = np.asarray(references, dtype=np.intp)
    has = reference >= 0
    frame = np.where(has[None, :, None], global_quaternions[:, np.maximum(reference, 0)], [0.0, 0.0, 0.0, 1.0])
    local = multiply(conjugate(frame), global_quaternions)
    local_valid = valid & np.where(has[None, :], valid[:, np.maximum(reference, 0)], True)
    return local, local_valid


def conjugate(q: FloatArray) -> FloatArray:
    result: FloatArray = q * np.array([-1.0, -1.0, -1.0, 1.0])
    return result


def multiply(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton products ``a * b`` of scalar-last quaternions (..., 4) (apply ``b``, then ``a``)."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    result: FloatArray = np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )
    return result


def to_quaternions(matrices: FloatArray) -> FloatArray:
    """Scalar-last quaternions (..., 4) of rotation matrices (..., 3, 3)."""
    flat = Rotation.from_matrix(matrices.reshape(-1, 3, 3), assume_valid=True).as_quat()
    result: FloatArray = flat.reshape((*matrices.shape[:-2], 4))
    return result


def continuous_signs(quaternions: FloatArray, previous: FloatArray | None = None) -> FloatArray:
    """``quaternions`` (T, J, 4) with signs flipped so each is within 90° of the one before it."""
    if previous is None:
        steps = np.sign(np.sum(quaternions[1:] * quaternions[:-1], axis=-1))
        first = np.ones((1, *quaternions.shape[1:-1]))
    else:
        chain = np.concatenate([previous[None], quaternions])
        steps = np.sign(np.sum(chain[1:] * chain[:-1], axis=-1))[1:]
        first = np.sign(np.sum(quaternions[:1] * previous[None], axis=-1))
    signs = np.cumprod(np.concatenate([np.where(first == 0, 1.0, first), np.where(steps == 0, 1.0, steps)]), axis=0)
    result: FloatArray = quaternions * signs[..., None]
    return result


def euler_degrees(
    quaternions: FloatArray,
    valid: BoolArray,
    orders: Sequence[str],
    previous: FloatArray | None = None,
) -> FloatArray:
    """Intrinsic Euler angles (T, J, 3) of (T, J, 4) rotations in each joint's order, unwrapped
    over time (NaN where invalid).

    ``previous`` (J, 3) is the last frame's output, so a live stage unwraps across calls.
    """
    frames, joints = valid.shape
    raw = np.zeros((frames, joints, 3))
    for order in sorted(set(orders)):
        members = [j for j, o in enumerate(orders) if o == order]
        rotation = Rotation.from_quat(quaternions[:, members].reshape(-1, 4))
        # At gimbal lock scipy's own choice of the third angle is kept, without a warning per frame.
        angles = rotation.as_euler(cast(Any, order), degrees=True, suppress_warnings=True)
        raw[:, members] = angles.reshape(frames, len(members), 3)
    return unwrap_degrees(raw, valid, previous)


def unwrap_degrees(angles: FloatArray, valid: BoolArray, previous: FloatArray | None = None) -> FloatArray:
    """Degrees (T, J, 3) made continuous over the valid frames of each joint (and from ``previous``)."""
    if previous is None and valid.all():
        unwrapped: FloatArray = np.degrees(np.unwrap(np.radians(angles), axis=0))
        return unwrapped
    series = np.where(valid[..., None], angles, np.nan)
    if previous is not None:
        series = np.concatenate([previous[None], series])
    filled = series.copy()
    frames = len(filled)
    index = np.where(np.isfinite(filled), np.arange(frames)[:, None, None], 0)
    np.maximum.accumulate(index, axis=0, out=index)
    carried = np.take_along_axis(filled, index, axis=0)
    before = np.concatenate([np.full_like(carried[:1], np.nan), carried[:-1]])
    difference = series - before
    step = np.where(
        np.isfinite(series) & np.isfinite(before),
        difference - 360.0 * np.round(difference / 360.0),
        np.where(np.isfinite(series), series, 0.0),  # the first valid value starts the path as it is
    )
    path = np.cumsum(step, axis=0)
    result: FloatArray = np.where(np.isfinite(series), path, np.nan)
    return result[1:] if previous is not None else result


def apply_conventions(
    euler: FloatArray, signs: FloatArray, columns: Sequence[Sequence[int]], offsets: FloatArray
) -> FloatArray:
    """Reported angles: ``signs[j, k] * euler[..., j, columns[j][k]] + offsets[j, k]``."""
    index = np.asarray(columns, dtype=np.intp)
    picked = np.take_along_axis(euler, np.broadcast_to(index, euler.shape), axis=-1)
    result: FloatArray = picked * signs + offsets
    return result

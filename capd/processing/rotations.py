"""Joint rotations (segment frames from points or joint positions, local rotations, Euler); no SDF.

Arrays over (T, J): quaternions scalar-last, rotation matrices (T, J, 3, 3). No SDF and no
frames here. Work is batched over joints (a ``RotationSolver`` plans it once per skeleton, level
by level of the tree) so that one live frame costs a few dozen array operations. Euler angles are
intrinsic (scipy's uppercase sequences), unwrapped over time, and quaternion signs are kept
continuous (q and −q are the same rotation; filters and slerp need neighbours on one hemisphere).
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Sequence
from typing import Any, cast

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from capd.frame import BoolArray, FloatArray
from capd.processing.rigid import cross

IndexArray = npt.NDArray[np.intp]

_MIN_LENGTH_M = 1e-9
_MIN_SPREAD = 0.05  # children closer than this to one line (share of the largest spread) count as one
_IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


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
    k = cross(a, b)
    c = np.sum(a * b, axis=-1)[..., None, None]
    opposite = c < -1.0 + 1e-9
    if np.any(opposite):
        helper = np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
        perpendicular = _unit(cross(a, helper))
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
        self.multi_list = multi
        self.multi_child_lists = [children[joint] for joint in multi]
        self.multi_padded = not self.multi_mask.all()  # joints with fewer children than the widest
        self.multi_rest_t = np.swapaxes(np.where(self.multi_mask[..., None], rest[self.multi_children], 0.0), -1, -2)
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
        self.frame_levels = [
            (
                at.tolist(),
                [
                    (int(j), int(c), int(p), tuple(r.tolist()))
                    for j, c, p, r in zip(swing, self.swing_children_all[share], parent, rest_units, strict=True)
                ],
                list(zip(leaf.tolist(), leaf_parent.tolist(), strict=True)),
            )
            for at, swing, share, parent, rest_units, leaf, leaf_parent in self.levels
        ]

    def _multi_rotations(self, positions: FloatArray) -> FloatArray:
        """Kabsch rotations (T, M, 3, 3) of the joints with several children."""
        current = positions[:, self.multi_children] - positions[:, self.multi, None, :]
        if self.multi_padded:
            current = np.where(self.multi_mask[..., None], current, 0.0)
        covariance = self.multi_rest_t @ current
        u, _, vt = np.linalg.svd(covariance)
        rotation = u @ vt
        reflected = np.linalg.det(rotation) < 0.0
        if reflected.any():
            vt[reflected, 2, :] *= -1.0
            rotation = u @ vt
        result: FloatArray = np.swapaxes(rotation, -1, -2)
        return result

    def _solve_frame(
        self, positions: FloatArray, valid: BoolArray, known: FloatArray | None, known_valid: BoolArray | None
    ) -> tuple[FloatArray, BoolArray]:
        """``solve`` for one frame, in plain floats: a live frame is a few hundred operations on
        3-vectors, where numpy's cost per call would outweigh the arithmetic several times."""
        joints = len(valid)
        rotation: list[Sequence[float]] = [_IDENTITY] * (joints + 1)
        ok = [False] * joints + [True]
        points = positions.tolist()
        seen = valid.tolist()
        if self.multi.size:
            multi = self._multi_rotations(positions[None])[0].reshape(-1, 9).tolist()
            for joint, matrix, children in zip(self.multi_list, multi, self.multi_child_lists, strict=True):
                rotation[joint] = matrix
                ok[joint] = seen[joint] and all(seen[child] for child in children)
        known_rows = None if known is None or known_valid is None else (known[0], known_valid[0].tolist())
        for at, swings, leaves in self.frame_levels:
            for joint, child, parent, rest in swings:
                rotation[joint] = _swing_floats(rotation[parent], rest, points[joint], points[child])
                ok[joint] = seen[joint] and seen[child]
            for joint, parent in leaves:
                rotation[joint] = rotation[parent]
                ok[joint] = ok[parent] and seen[joint]
            if known_rows is not None:
                for joint in at:
                    if known_rows[1][joint]:
                        rotation[joint] = known_rows[0][joint].ravel().tolist()
                        ok[joint] = True
        flat = np.fromiter(itertools.chain.from_iterable(rotation[:joints]), dtype=np.float64, count=9 * joints)
        matrices: FloatArray = flat.reshape(1, joints, 3, 3)
        return matrices, np.array([ok[:joints]], dtype=bool)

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
        if frames == 1:
            return self._solve_frame(positions[0], valid[0], known, known_valid)
        result = np.empty((frames, joints + 1, 3, 3))  # the last slot is the world, parent of roots
        result[:] = np.eye(3)
        result_valid = np.zeros((frames, joints + 1), dtype=bool)
        result_valid[:, joints] = True
        if self.multi.size:
            result[:, self.multi] = self._multi_rotations(positions)
            kids_valid = (valid[:, self.multi_children] | ~self.multi_mask).all(axis=-1)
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


def _swing_floats(
    parent: Sequence[float], rest: tuple[float, float, float], start: list[float], end: list[float]
) -> Sequence[float]:
    """One swing joint's rotation (row-major 3×3): ``_swing`` of the parent-rotated unit rest
    direction onto the unit direction ``start`` → ``end``, times the parent's rotation."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = parent
    rx, ry, rz = rest
    ux, uy, uz = a0 * rx + a1 * ry + a2 * rz, a3 * rx + a4 * ry + a5 * rz, a6 * rx + a7 * ry + a8 * rz
    bx, by, bz = end[0] - start[0], end[1] - start[1], end[2] - start[2]
    length = math.sqrt(bx * bx + by * by + bz * bz)
    if length < _MIN_LENGTH_M:
        return parent
    bx, by, bz = bx / length, by / length, bz / length
    c = ux * bx + uy * by + uz * bz
    if c < -1.0 + 1e-9:  # opposite directions: the half turn of ``_swing``
        half_turn = _swing(np.array([ux, uy, uz]), np.array([bx, by, bz]))
        return tuple((half_turn @ np.array(parent).reshape(3, 3)).ravel().tolist())
    kx, ky, kz = uy * bz - uz * by, uz * bx - ux * bz, ux * by - uy * bx
    f = 1.0 / (1.0 + c)
    s0, s1, s2 = 1.0 - (ky * ky + kz * kz) * f, -kz + kx * ky * f, ky + kx * kz * f
    s3, s4, s5 = kz + kx * ky * f, 1.0 - (kx * kx + kz * kz) * f, -kx + ky * kz * f
    s6, s7, s8 = -ky + kx * kz * f, kx + ky * kz * f, 1.0 - (kx * kx + ky * ky) * f
    return (
        s0 * a0 + s1 * a3 + s2 * a6,
        s0 * a1 + s1 * a4 + s2 * a7,
        s0 * a2 + s1 * a5 + s2 * a8,
        s3 * a0 + s4 * a3 + s5 * a6,
        s3 * a1 + s4 * a4 + s5 * a7,
        s3 * a2 + s4 * a5 + s5 * a8,
        s6 * a0 + s7 * a3 + s8 * a6,
        s6 * a1 + s7 * a4 + s8 * a7,
        s6 * a2 + s7 * a5 + s8 * a8,
    )


def local_rotations(
    global_matrices: FloatArray, valid: BoolArray, references: Sequence[int]
) -> tuple[FloatArray, BoolArray]:
    """Each joint's rotation matrix (T, J, 3, 3) in its reference joint's frame (its parent, usually).

    A joint whose reference is -1 (the root) keeps its global rotation.
    """
    slot, root = _reference_slots(tuple(references))
    frame = global_matrices[:, slot]
    frame[:, root] = np.eye(3)
    local: FloatArray = np.swapaxes(frame, -1, -2) @ global_matrices
    local_valid = valid & (valid[:, slot] | root)
    return local, local_valid


@functools.lru_cache(maxsize=64)
def _reference_slots(references: tuple[int, ...]) -> tuple[IndexArray, BoolArray]:
    """Each joint's reference joint (0 for a root, a placeholder) and which joints are roots."""
    reference = np.asarray(references, dtype=np.intp)
    return np.maximum(reference, 0), reference < 0


def to_quaternions(matrices: FloatArray) -> FloatArray:
    """Scalar-last quaternions (..., 4) of rotation matrices (..., 3, 3)."""
    flat = Rotation.from_matrix(matrices.reshape(-1, 3, 3), assume_valid=True).as_quat()
    result: FloatArray = flat.reshape((*matrices.shape[:-2], 4))
    return result


def continuous_signs(quaternions: FloatArray, previous: FloatArray | None = None) -> FloatArray:
    """``quaternions`` (T, J, 4) with signs flipped so each is within 90° of the one before it."""
    if previous is not None and len(quaternions) == 1:  # a live frame: turn back what faces away
        away = np.sum(quaternions[0] * previous, axis=-1) < 0.0
        flipped: FloatArray = np.where(away[None, :, None], -quaternions, quaternions)
        return flipped
    steps = np.sign(np.sum(quaternions[1:] * quaternions[:-1], axis=-1))
    if previous is None:
        first = np.ones((1, *quaternions.shape[1:-1]))
    else:
        first = np.sign(np.sum(quaternions[:1] * previous, axis=-1))
    signs = np.concatenate([first, steps]) if len(steps) else first
    signs[signs == 0] = 1.0  # a quaternion at 90° from the one before keeps its sign
    if len(steps):
        signs = np.cumprod(signs, axis=0)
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
    return euler_from_matrices(_quaternion_matrices(quaternions), valid, orders, previous)


def euler_from_matrices(
    matrices: FloatArray,
    valid: BoolArray,
    orders: Sequence[str],
    previous: FloatArray | None = None,
) -> FloatArray:
    """``euler_degrees`` of rotation matrices (T, J, 3, 3)."""
    return unwrap_degrees(_tait_bryan(matrices, tuple(orders)), valid, previous)


@functools.lru_cache(maxsize=64)
def _axes_of(orders: tuple[str, ...]) -> tuple[IndexArray, FloatArray, FloatArray]:
    """Per joint, the flat indices (joint·9 + row·3 + column) of the matrix entries R_ik, R_jk,
    R_kk, R_ij and R_ii of its intrinsic order (i, j, k), as rows of one array; the parity sign
    ε of (i, j, k) and −ε."""
    axes = np.array([["XYZ".index(letter) for letter in order] for order in orders], dtype=np.intp).reshape(-1, 3)
    cyclic = (axes[:, 1] - axes[:, 0]) % 3 == 1
    i, j, k = axes[:, 0], axes[:, 1], axes[:, 2]
    base = 9 * np.arange(len(orders))
    entries = np.stack([base + 3 * a + b for a, b in ((i, k), (j, k), (k, k), (i, j), (i, i))])
    return entries, np.where(cyclic, 1.0, -1.0), np.where(cyclic, -1.0, 1.0)


def _tait_bryan(matrices: FloatArray, orders: tuple[str, ...]) -> FloatArray:
    """Intrinsic Tait-Bryan angles (T, J, 3) in degrees of rotation matrices (T, J, 3, 3),
    R = R_i(a)·R_j(b)·R_k(c) per joint.

    Closed form: b = asin(ε·R_ik), a = atan2(−ε·R_jk, R_kk), c = atan2(−ε·R_ij, R_ii) with ε the
    parity of (i, j, k). Near gimbal lock (|R_ik| ≈ 1) the rows go to scipy, which keeps the
    first angle and sets the third to zero.
    """
    entries, parity, negated = _axes_of(orders)
    ik, jk, kk, ij, ii = matrices.reshape(len(matrices), -1)[:, entries].transpose(1, 0, 2)
    sine = np.minimum(np.maximum(parity * ik, -1.0), 1.0)
    first = np.arctan2(negated * jk, kk)
    third = np.arctan2(negated * ij, ii)
    result: FloatArray = np.degrees(np.stack([first, np.arcsin(sine), third], axis=-1))
    locked = np.abs(sine) > 1.0 - 1e-9
    if locked.any():
        for t, joint_index in zip(*np.nonzero(locked), strict=True):
            rotation = Rotation.from_matrix(matrices[t, joint_index])
            order = cast(Any, orders[joint_index])
            result[t, joint_index] = rotation.as_euler(order, degrees=True, suppress_warnings=True)
    return result


def _quaternion_matrices(q: FloatArray) -> FloatArray:
    """Rotation matrices (..., 3, 3) of unit scalar-last quaternions (..., 4)."""
    x, y, z, w = np.moveaxis(q, -1, 0)
    result: FloatArray = np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - z * w),
            2 * (x * z + y * w),
            2 * (x * y + z * w),
            1 - 2 * (x * x + z * z),
            2 * (y * z - x * w),
            2 * (x * z - y * w),
            2 * (y * z + x * w),
            1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    ).reshape((*q.shape[:-1], 3, 3))
    return result


def unwrap_degrees(angles: FloatArray, valid: BoolArray, previous: FloatArray | None = None) -> FloatArray:
    """Degrees (T, J, 3) made continuous over the valid frames of each joint (and from ``previous``)."""
    if previous is None and valid.all():
        unwrapped: FloatArray = np.degrees(np.unwrap(np.radians(angles), axis=0))
        return unwrapped
    if previous is not None and len(angles) == 1:  # a live frame: the general path's one step
        difference = angles - previous
        step = previous + (difference - 360.0 * np.round(difference / 360.0))
        one: FloatArray = np.where(valid[..., None], np.where(np.isfinite(previous), step, angles), np.nan)
        return one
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
    euler: FloatArray, signs: FloatArray, columns: IndexArray | Sequence[Sequence[int]], offsets: FloatArray
) -> FloatArray:
    """Reported angles: ``signs[j, k] * euler[..., j, columns[j][k]] + offsets[j, k]``."""
    index = np.asarray(columns, dtype=np.intp)
    picked = euler[..., np.arange(len(index))[:, None], index]
    result: FloatArray = picked * signs + offsets
    return result

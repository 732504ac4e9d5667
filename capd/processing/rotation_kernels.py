"""Compiled loops for joint rotations (pose, segment frames, local rotations, Euler, signs); no planning, no SDF.

Every kernel loops over T frames, so a live frame (T = 1) and a whole take run the same code.
``capd.processing.rotations`` plans the per-skeleton index arrays these take and wraps them in
typed functions; ``capd.stages.angles`` glues them to an SDF. Matrices are (..., 3, 3),
quaternions scalar-last (..., 4) like scipy, whose conventions they follow (matrix → quaternion
by the largest of the diagonal and the trace; rotation vectors with w ≥ 0).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from capd.frame import BoolArray, FloatArray
from capd.jit import kernel
from capd.processing.rigid import rotation_of

IndexArray = npt.NDArray[np.intp]


class PosePlan(NamedTuple):
    """Joint j's member channels ``member_channel[member_start[j]:member_start[j + 1]]`` with
    their weights, its frame points (J, 4: origin, x, y, z channels; -1 if none) and its
    rotation channel (J,; -1 if none)."""

    member_start: IndexArray
    member_channel: IndexArray
    member_weight: FloatArray
    frame_points: IndexArray
    rotation_channel: IndexArray


class SolverPlan(NamedTuple):
    """Per joint its parent, kind, swing child and unit rest direction of that child (J, 3), and
    the children ``kabsch_child[kabsch_start[j]:kabsch_start[j + 1]]`` a KABSCH joint fits, with
    their rest offsets (K, 3)."""

    parents: IndexArray
    kind: IndexArray
    swing_child: IndexArray
    swing_rest: FloatArray
    kabsch_start: IndexArray
    kabsch_child: IndexArray
    kabsch_rest: FloatArray


class AnglePlan(NamedTuple):
    """Per joint its reference joint (-1: the world), Euler axes (J, 3), and the reported angles'
    signs, columns and offsets (J, 3 each): angle k is ``signs[k] · euler[columns[k]] + offsets[k]``."""

    reference: IndexArray
    axes: IndexArray
    signs: FloatArray
    columns: IndexArray
    offsets: FloatArray


class AngleMemory(NamedTuple):
    """What the live angles carry between frames, updated in place by ``local_angles``: the last
    local quaternions (J, 4) and the last raw Euler angles (J, 3; NaN where none yet)."""

    quaternions: FloatArray
    euler: FloatArray


KABSCH = 0  # a joint whose observed children span more than a line: the best fit of their offsets
SWING = 1  # a joint with one observed child (or children in a line): its parent's, then a swing
FOLLOW = 2  # a joint without observed children, or unobserved: its parent's rotation

MIN_LENGTH_M = 1e-9  # a direction shorter than this has none
_OPPOSITE = -1.0 + 1e-9  # directions whose cosine is below this are turned half around
_LOCKED = 1.0 - 1e-9  # |sin| of the middle Euler angle above which the outer two share one axis


# Kernels copy matrices entry by entry: numba compiles an array-to-array assignment (or np.eye)
# in seconds, a loop in milliseconds.


@kernel
def copy_matrix(source: FloatArray, out: FloatArray) -> None:
    """``out`` (3, 3) = ``source`` (3, 3)."""
    for r in range(3):
        for s in range(3):
            out[r, s] = source[r, s]


@kernel
def set_identity(out: FloatArray) -> None:
    """``out`` (3, 3) = the identity."""
    for r in range(3):
        for s in range(3):
            out[r, s] = 1.0 if r == s else 0.0


@kernel
def normalise(quaternion: FloatArray) -> None:
    """Scale ``quaternion`` (4,) in place to unit length (zero: the identity)."""
    norm = math.sqrt(quaternion[0] ** 2 + quaternion[1] ** 2 + quaternion[2] ** 2 + quaternion[3] ** 2)
    if norm == 0.0:
        quaternion[:] = 0.0
        quaternion[3] = 1.0
        return
    for c in range(4):
        quaternion[c] /= norm


@kernel
def compose(p: FloatArray, q: FloatArray, out: FloatArray) -> None:
    """``out`` (4,) the unit quaternion of the rotation p·q (q first, then p)."""
    out[0] = p[3] * q[0] + q[3] * p[0] + (p[1] * q[2] - p[2] * q[1])
    out[1] = p[3] * q[1] + q[3] * p[1] + (p[2] * q[0] - p[0] * q[2])
    out[2] = p[3] * q[2] + q[3] * p[2] + (p[0] * q[1] - p[1] * q[0])
    out[3] = p[3] * q[3] - p[0] * q[0] - p[1] * q[1] - p[2] * q[2]
    normalise(out)


@kernel
def rotation_vector(quaternion: FloatArray, out: FloatArray) -> None:
    """``out`` (3,) the rotation vector (axis × angle, angle in [0, π]) of a unit quaternion (4,)."""
    x, y, z, w = quaternion[0], quaternion[1], quaternion[2], quaternion[3]
    if w < 0.0 or (w == 0.0 and (x < 0.0 or (x == 0.0 and (y < 0.0 or (y == 0.0 and z < 0.0))))):
        x, y, z, w = -x, -y, -z, -w  # the same rotation with w ≥ 0, as scipy picks it
    angle = 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), w)
    # angle / sin(angle / 2), by its series near 0 where the division would lose precision
    scale = 2.0 + angle * angle / 12.0 + 7.0 * angle**4 / 2880.0 if angle <= 1e-3 else angle / math.sin(angle / 2.0)
    out[0], out[1], out[2] = scale * x, scale * y, scale * z


@kernel
def quaternion_of_vector(vector: FloatArray, out: FloatArray) -> None:
    """``out`` (4,) the unit quaternion of a rotation vector (3,)."""
    angle = math.sqrt(vector[0] ** 2 + vector[1] ** 2 + vector[2] ** 2)
    # sin(angle / 2) / angle, by its series near 0
    scale = 0.5 - angle * angle / 48.0 + angle**4 / 3840.0 if angle <= 1e-3 else math.sin(angle / 2.0) / angle
    out[0], out[1], out[2], out[3] = scale * vector[0], scale * vector[1], scale * vector[2], math.cos(angle / 2.0)


@kernel
def quaternion_of(matrix: FloatArray, out: FloatArray) -> None:
    """``out`` (4,) the unit quaternion of a rotation matrix (3, 3), as scipy computes it."""
    trace = matrix[0, 0] + matrix[1, 1] + matrix[2, 2]
    choice = 0
    for axis in range(1, 3):
        if matrix[axis, axis] > matrix[choice, choice]:
            choice = axis
    if trace > matrix[choice, choice]:
        out[0] = matrix[2, 1] - matrix[1, 2]
        out[1] = matrix[0, 2] - matrix[2, 0]
        out[2] = matrix[1, 0] - matrix[0, 1]
        out[3] = 1.0 + trace
    else:
        i = choice
        j = (i + 1) % 3
        k = (j + 1) % 3
        out[i] = 1.0 - trace + 2.0 * matrix[i, i]
        out[j] = matrix[j, i] + matrix[i, j]
        out[k] = matrix[k, i] + matrix[i, k]
        out[3] = matrix[k, j] - matrix[j, k]
    normalise(out)


@kernel
def matrix_of(quaternion: FloatArray, out: FloatArray) -> None:
    """``out`` (3, 3) the rotation matrix of a quaternion (4,), normalised first (zero: the identity)."""
    unit = quaternion.copy()
    normalise(unit)
    x, y, z, w = unit[0], unit[1], unit[2], unit[3]
    out[0, 0] = x * x - y * y - z * z + w * w
    out[1, 0] = 2.0 * (x * y + z * w)
    out[2, 0] = 2.0 * (x * z - y * w)
    out[0, 1] = 2.0 * (x * y - z * w)
    out[1, 1] = -x * x + y * y - z * z + w * w
    out[2, 1] = 2.0 * (y * z + x * w)
    out[0, 2] = 2.0 * (x * z + y * w)
    out[1, 2] = 2.0 * (y * z - x * w)
    out[2, 2] = -x * x - y * y + z * z + w * w


@kernel
def joint_pose(
    positions: FloatArray,
    valid: BoolArray,
    rotations: FloatArray,
    plan: PosePlan,
    with_known: bool,
) -> tuple[FloatArray, BoolArray, FloatArray, BoolArray]:
    """Joint positions (T, J, 3) and validity from channels (T, C, 3), and known segment rotations
    (T, J, 3, 3) with validity ((0, J, ...) unless ``with_known``).

    Joint j is the weighted sum of its member channels and is valid where all of them are (and
    it has any). A joint with frame points gets the rotation nearest the unit directions from
    the origin to the three points; one with a rotation channel that channel's rotation (T, C, 4)
    when ``rotations`` has frames.
    """
    member_start, member_channel, member_weight = plan.member_start, plan.member_channel, plan.member_weight
    frame_points, rotation_channel = plan.frame_points, plan.rotation_channel
    frames, joints = valid.shape[0], member_start.size - 1
    joint_positions = np.zeros((frames, joints, 3))
    joint_valid = np.zeros((frames, joints), dtype=np.bool_)
    known_frames = frames if with_known else 0
    known = np.empty((known_frames, joints, 3, 3))
    known_valid = np.zeros((known_frames, joints), dtype=np.bool_)
    axes = np.empty((3, 3))
    for t in range(frames):
        for j in range(joints):
            seen = member_start[j + 1] > member_start[j]
            for m in range(member_start[j], member_start[j + 1]):
                channel = member_channel[m]
                if valid[t, channel]:
                    for c in range(3):
                        joint_positions[t, j, c] += member_weight[m] * positions[t, channel, c]
                else:
                    seen = False
            joint_valid[t, j] = seen
            if not with_known:
                continue
            set_identity(known[t, j])
            if frame_points[j, 0] >= 0:
                origin = frame_points[j, 0]
                for column in range(3):
                    point = frame_points[j, column + 1]
                    length = 0.0
                    for c in range(3):
                        length += (positions[t, point, c] - positions[t, origin, c]) ** 2
                    length = max(math.sqrt(length), MIN_LENGTH_M)
                    for c in range(3):
                        # transposed: the rotation nearest A maximises tr(Rᵀ·A), Horn's fit of Aᵀ
                        axes[column, c] = (positions[t, point, c] - positions[t, origin, c]) / length
                copy_matrix(rotation_of(axes), known[t, j])
                known_valid[t, j] = (
                    valid[t, origin] and valid[t, frame_points[j, 1]] and valid[t, frame_points[j, 2]]
                ) and valid[t, frame_points[j, 3]]
            if rotation_channel[j] >= 0 and rotations.shape[0] > 0:
                matrix_of(rotations[t, rotation_channel[j]], known[t, j])
                known_valid[t, j] = valid[t, rotation_channel[j]]
    return joint_positions, joint_valid, known, known_valid


@kernel
def _swing(parent: FloatArray, rest: FloatArray, start: FloatArray, end: FloatArray, out: FloatArray) -> None:
    """``out`` (3, 3): the smallest rotation turning the parent-rotated unit ``rest`` direction onto
    the direction ``start`` → ``end``, times ``parent``. Rodrigues with k = a×b and c = a·b,
    S = I + [k]× + [k]×²/(1 + c); opposite directions turn 180° about an axis perpendicular to a."""
    ux = parent[0, 0] * rest[0] + parent[0, 1] * rest[1] + parent[0, 2] * rest[2]
    uy = parent[1, 0] * rest[0] + parent[1, 1] * rest[1] + parent[1, 2] * rest[2]
    uz = parent[2, 0] * rest[0] + parent[2, 1] * rest[1] + parent[2, 2] * rest[2]
    bx, by, bz = end[0] - start[0], end[1] - start[1], end[2] - start[2]
    length = math.sqrt(bx * bx + by * by + bz * bz)
    if length < MIN_LENGTH_M:
        copy_matrix(parent, out)
        return
    bx, by, bz = bx / length, by / length, bz / length
    c = ux * bx + uy * by + uz * bz
    turn = np.empty((3, 3))
    if c < _OPPOSITE:
        hx, hy = (1.0, 0.0) if abs(ux) < 0.9 else (0.0, 1.0)
        px, py, pz = -uz * hy, uz * hx, ux * hy - uy * hx  # u × helper
        norm = max(math.sqrt(px * px + py * py + pz * pz), MIN_LENGTH_M)
        p = (px / norm, py / norm, pz / norm)
        for r in range(3):
            for s in range(3):
                turn[r, s] = 2.0 * p[r] * p[s] - (1.0 if r == s else 0.0)
    else:
        kx, ky, kz = uy * bz - uz * by, uz * bx - ux * bz, ux * by - uy * bx
        f = 1.0 / (1.0 + c)
        turn[0, 0], turn[0, 1], turn[0, 2] = 1.0 - (ky * ky + kz * kz) * f, -kz + kx * ky * f, ky + kx * kz * f
        turn[1, 0], turn[1, 1], turn[1, 2] = kz + kx * ky * f, 1.0 - (kx * kx + kz * kz) * f, -kx + ky * kz * f
        turn[2, 0], turn[2, 1], turn[2, 2] = -ky + kx * kz * f, kx + ky * kz * f, 1.0 - (kx * kx + ky * ky) * f
    for r in range(3):
        for s in range(3):
            out[r, s] = turn[r, 0] * parent[0, s] + turn[r, 1] * parent[1, s] + turn[r, 2] * parent[2, s]


@kernel
def solve_rotations(
    positions: FloatArray,
    valid: BoolArray,
    known: FloatArray,
    known_valid: BoolArray,
    plan: SolverPlan,
) -> tuple[FloatArray, BoolArray]:
    """Global rotations (T, J, 3, 3) and validity of joints (parents first) from joint positions
    (T, J, 3); ``known`` rotations (T, J, 3, 3; or none, (0, J, 3, 3)) win where ``known_valid``.

    Per joint kind: KABSCH fits the rest offsets of its children onto their current offsets;
    SWING turns its parent's rotation so the child's unit rest direction points at the child;
    FOLLOW takes its parent's (the identity for a root).
    """
    parents, kind, swing_child, swing_rest = plan.parents, plan.kind, plan.swing_child, plan.swing_rest
    kabsch_start, kabsch_child, kabsch_rest = plan.kabsch_start, plan.kabsch_child, plan.kabsch_rest
    frames, joints = valid.shape
    out = np.empty((frames, joints, 3, 3))
    ok = np.zeros((frames, joints), dtype=np.bool_)
    identity = np.empty((3, 3))
    set_identity(identity)
    covariance = np.empty((3, 3))
    for t in range(frames):
        for j in range(joints):
            parent = parents[j]
            if kind[j] == KABSCH:
                covariance[:] = 0.0
                seen = valid[t, j]
                for m in range(kabsch_start[j], kabsch_start[j + 1]):
                    child = kabsch_child[m]
                    seen = seen and valid[t, child]
                    for r in range(3):
                        for s in range(3):
                            covariance[r, s] += kabsch_rest[m, r] * (positions[t, child, s] - positions[t, j, s])
                copy_matrix(rotation_of(covariance), out[t, j])
                ok[t, j] = seen
            elif kind[j] == SWING:
                child = swing_child[j]
                frame = out[t, parent] if parent >= 0 else identity
                _swing(frame, swing_rest[j], positions[t, j], positions[t, child], out[t, j])
                ok[t, j] = valid[t, j] and valid[t, child]
            elif parent >= 0:
                copy_matrix(out[t, parent], out[t, j])
                ok[t, j] = ok[t, parent] and valid[t, j]
            else:
                set_identity(out[t, j])
                ok[t, j] = valid[t, j]
            if known_valid.shape[0] > 0 and known_valid[t, j]:
                copy_matrix(known[t, j], out[t, j])
                ok[t, j] = True
    return out, ok


@kernel
def _tait_bryan(matrix: FloatArray, axes: IndexArray, out: FloatArray) -> None:
    """``out`` (3,) intrinsic Tait-Bryan angles in degrees, R = R_i(a)·R_j(b)·R_k(c) for ``axes``
    (i, j, k): b = asin(ε·R_ik), a = atan2(−ε·R_jk, R_kk), c = atan2(−ε·R_ij, R_ii) with ε the
    parity of (i, j, k). Near gimbal lock (|R_ik| ≈ 1) only a ± c is defined: c is 0 (as scipy
    sets it), a = atan2(ε·R_kj, R_jj), and b comes from atan2, which keeps its precision there."""
    i, j, k = axes[0], axes[1], axes[2]
    parity = 1.0 if (j - i) % 3 == 1 else -1.0
    sine = min(max(parity * matrix[i, k], -1.0), 1.0)
    if abs(sine) > _LOCKED:
        out[0] = math.degrees(math.atan2(parity * matrix[k, j], matrix[j, j]))
        out[1] = math.degrees(math.atan2(sine, math.hypot(matrix[i, i], matrix[i, j])))
        out[2] = 0.0
    else:
        out[0] = math.degrees(math.atan2(-parity * matrix[j, k], matrix[k, k]))
        out[1] = math.degrees(math.asin(sine))
        out[2] = math.degrees(math.atan2(-parity * matrix[i, j], matrix[i, i]))


@kernel
def _unwrap(angles: FloatArray, previous: FloatArray) -> None:
    """``angles`` (3,) in degrees moved by whole turns to within 180° of ``previous`` (NaN: as
    they are), which then becomes them: unwrapping one step at a time."""
    for c in range(3):
        if not math.isnan(previous[c]):
            difference = angles[c] - previous[c]
            angles[c] = previous[c] + (difference - 360.0 * np.rint(difference / 360.0))
        previous[c] = angles[c]


@kernel
def euler_series(matrices: FloatArray, valid: BoolArray, axes: IndexArray, previous: FloatArray) -> FloatArray:
    """Intrinsic Euler angles (T, J, 3) in degrees of rotations (T, J, 3, 3), each joint in its
    ``axes`` (J, 3) order, unwrapped over its valid frames from ``previous`` (J, 3; NaN where
    none), which is left holding the last valid angles; NaN where not ``valid``."""
    frames, joints = valid.shape
    out = np.full((frames, joints, 3), np.nan)
    for t in range(frames):
        for j in range(joints):
            if valid[t, j]:
                _tait_bryan(matrices[t, j], axes[j], out[t, j])
                _unwrap(out[t, j], previous[j])
    return out


@kernel
def _continue_sign(quaternion: FloatArray, previous: FloatArray) -> None:
    """``quaternion`` (4,) negated if it faces away from ``previous`` (q and −q are one rotation),
    which then becomes it."""
    dot = 0.0
    for c in range(4):
        dot += quaternion[c] * previous[c]
    for c in range(4):
        if dot < 0.0:
            quaternion[c] = -quaternion[c]
        previous[c] = quaternion[c]


@kernel
def continue_signs(quaternions: FloatArray, previous: FloatArray) -> None:
    """Flip quaternions (T, J, 4) in place so each is within 90° of the one before it, the first
    of ``previous`` (J, 4), which is left holding the last."""
    for t in range(quaternions.shape[0]):
        for j in range(quaternions.shape[1]):
            _continue_sign(quaternions[t, j], previous[j])


@kernel
def local_angles(
    global_matrices: FloatArray,
    global_valid: BoolArray,
    plan: AnglePlan,
    state: AngleMemory,
    started: bool,
) -> tuple[FloatArray, FloatArray, BoolArray, FloatArray]:
    """Global quaternions, local quaternions (each joint's rotation in its reference joint's
    frame), their validity and reported local Euler angles (degrees, NaN where invalid) of
    global rotations (T, J, 3, 3).

    ``state`` is the last local quaternions (J, 4) and raw Euler angles (J, 3; NaN where none),
    from which signs continue and angles unwrap; the kernel leaves it holding this call's last.
    A series not yet ``started`` begins on the hemisphere of the quaternion product
    q_ref⁻¹·q_joint.
    """
    reference, axes, signs, columns, offsets = plan.reference, plan.axes, plan.signs, plan.columns, plan.offsets
    previous_quaternions, previous_euler = state.quaternions, state.euler
    frames, joints = global_valid.shape
    global_q = np.empty((frames, joints, 4))
    local_q = np.empty((frames, joints, 4))
    local_matrices = np.empty((frames, joints, 3, 3))
    local_valid = np.zeros((frames, joints), dtype=np.bool_)
    for t in range(frames):
        for j in range(joints):
            quaternion_of(global_matrices[t, j], global_q[t, j])
        for j in range(joints):
            ref = reference[j]
            if ref < 0:
                copy_matrix(global_matrices[t, j], local_matrices[t, j])
                local_valid[t, j] = global_valid[t, j]
            else:
                for r in range(3):
                    for s in range(3):
                        local_matrices[t, j, r, s] = (
                            global_matrices[t, ref, 0, r] * global_matrices[t, j, 0, s]
                            + global_matrices[t, ref, 1, r] * global_matrices[t, j, 1, s]
                            + global_matrices[t, ref, 2, r] * global_matrices[t, j, 2, s]
                        )
                local_valid[t, j] = global_valid[t, j] and global_valid[t, ref]
            quaternion_of(local_matrices[t, j], local_q[t, j])
            if t == 0 and not started:
                _product_hemisphere(global_q[0], ref, j, local_q[0, j], previous_quaternions[j])
            _continue_sign(local_q[t, j], previous_quaternions[j])
    euler = euler_series(local_matrices, local_valid, axes, previous_euler)
    reported = np.empty_like(euler)
    for t in range(frames):
        for j in range(joints):
            for k in range(3):
                reported[t, j, k] = signs[j, k] * euler[t, j, columns[j, k]] + offsets[j, k]
    return global_q, local_q, local_valid, reported


@kernel
def _product_hemisphere(global_q: FloatArray, ref: int, joint: int, local: FloatArray, out: FloatArray) -> None:
    """``out`` (4,) ±``local`` on the hemisphere of q_ref⁻¹·q_joint (q_ref the identity if -1)."""
    product = global_q[joint].copy()
    if ref >= 0:
        inverse = global_q[ref].copy()
        for c in range(3):
            inverse[c] = -inverse[c]
        compose(inverse, global_q[joint], product)
    dot = 0.0
    for c in range(4):
        dot += product[c] * local[c]
    sign = -1.0 if dot < 0.0 else 1.0
    for c in range(4):
        out[c] = sign * local[c]

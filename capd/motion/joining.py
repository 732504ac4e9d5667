"""Motions end to end: concatenation, transitions and loops, roots aligned on the ground; no blending of whole motions.

Root motion is done on the ground plane (capd is Z up): the second motion is turned about the
vertical axis and slid horizontally, as one rigid move, so that its body (the first joint that
branches, the pelvis of a human skeleton, else the root) starts where and facing the way the
first motion's body is at the seam; its height is left as it is. The move is applied to the
first joint between the root and the body that moves, so a still root stays where it is. The
facing is the body's local axis that lies most horizontal, projected on the ground. Over a
transition window rotations are slerped and positions mixed with an eased weight (3u² − 2u³).
Channel motions without a skeleton (markers, sensors) are joined as they are, without a move.
Analog channels (a C3D's force plates, EMG) are joined end to end with their frames; in a window
each frame keeps the samples of the operand it is nearer to, so every sample is a recorded one.
Operands whose analog channels differ (other labels, order, rate or calibration, or none) are
refused, naming them: a gait lab's analog is its force and EMG record, which must cover the
whole result under one calibration.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from capd.errors import FormatError
from capd.frame import FloatArray
from capd.motion.analog import check_joinable, chosen, joined
from capd.motion.clip import Motion, rest_offsets_differ, same_hierarchy, select
from capd.motion.interpolate import slerp, window_weights
from capd.motion.timing import resample
from capd.takes.model import TimeMarker

_AXES = np.eye(3)


def body_joint(motion: Motion) -> int | None:
    """The joint whose pose stands for the whole body: the first with more than one child, else the root."""
    skeleton = motion.skeleton
    if skeleton is None:
        return None
    for index in range(len(skeleton)):
        if len(skeleton.children(index)) > 1:
            return index
    return 0


def body_pose(motion: Motion, joint: int) -> tuple[FloatArray, FloatArray]:
    """Global positions (T, 3) and rotations (T, 4) of ``joint``, from the roots down."""
    assert motion.skeleton is not None
    path = []
    index = joint
    while index >= 0:
        path.append(index)
        index = motion.skeleton.joints[index].parent
    path.reverse()
    position = motion.positions[:, path[0]]
    rotation = Rotation.from_quat(motion.rotations[:, path[0]])
    for index in path[1:]:
        position = position + rotation.apply(motion.positions[:, index])
        rotation = rotation * Rotation.from_quat(motion.rotations[:, index])
    quaternions: FloatArray = rotation.as_quat()
    return position, quaternions


def facing_axis(rotation: FloatArray) -> FloatArray:
    """The body's local axis that lies most horizontal in the pose ``rotation`` (4,)."""
    directions = Rotation.from_quat(rotation).apply(_AXES)
    axis: FloatArray = _AXES[int(np.argmin(np.abs(directions[:, 2])))]
    return axis


def heading(rotation: FloatArray, axis: FloatArray) -> FloatArray:
    """The facing angle about Z (radians) of poses ``rotation`` (…, 4) along local ``axis``."""
    direction = Rotation.from_quat(rotation.reshape(-1, 4)).apply(axis)
    angle: FloatArray = np.arctan2(direction[:, 1], direction[:, 0]).reshape(rotation.shape[:-1])
    return angle


def carrier_joint(motion: Motion) -> int | None:
    """The joint a rigid move of the body is applied to: the first on the way from the root to the
    body that moves (skeletons such as Bandai's keep a still root under a moving pelvis)."""
    joint = body_joint(motion)
    if joint is None or motion.skeleton is None:
        return None
    path = []
    while joint >= 0:
        path.append(joint)
        joint = motion.skeleton.joints[joint].parent
    for index in reversed(path):
        if np.ptp(motion.positions[:, index], axis=0).max() > 0 or np.ptp(motion.rotations[:, index], axis=0).max() > 0:
            return index
    return path[-1]


def ground_move(motion: Motion, turn_rad: float, shift: FloatArray) -> Motion:
    """``motion`` turned by ``turn_rad`` about the vertical through the origin, then slid by ``shift`` (x, y)."""
    turn = Rotation.from_rotvec([0.0, 0.0, turn_rad])
    offset = np.array([shift[0], shift[1], 0.0])
    positions = motion.positions.copy()
    rotations = motion.rotations.copy()
    carrier = carrier_joint(motion)
    parent = -1 if carrier is None or motion.skeleton is None else motion.skeleton.joints[carrier].parent
    for moved in motion.roots() if carrier is None else [carrier]:
        if parent < 0:
            positions[:, moved] = turn.apply(positions[:, moved]) + offset
            if motion.rotates:
                rotations[:, moved] = (turn * Rotation.from_quat(rotations[:, moved])).as_quat()
            continue
        # the carrier's parents stay put: its local pose becomes P⁻¹·M·P·L for the parents' pose P
        parent_position, parent_quaternions = body_pose(motion, parent)
        parent_rotation = Rotation.from_quat(parent_quaternions)
        global_position = parent_position + parent_rotation.apply(positions[:, moved])
        moved_position = turn.apply(global_position) + offset
        positions[:, moved] = parent_rotation.inv().apply(moved_position - parent_position)
        local = Rotation.from_quat(rotations[:, moved])
        rotations[:, moved] = (parent_rotation.inv() * turn * parent_rotation * local).as_quat()
    return motion.replace(positions=positions, rotations=rotations, euler_deg=None)


def align(motion: Motion, frame: int, position: FloatArray, facing: float, axis: FloatArray) -> Motion:
    """``motion`` moved on the ground so its body at ``frame`` is at ``position`` (x, y) facing ``facing``."""
    joint = body_joint(motion)
    if joint is None:
        return motion
    body_position, body_rotation = body_pose(select(motion, slice(frame, frame + 1)), joint)
    turn = facing - float(heading(body_rotation[0], axis))
    turned = Rotation.from_rotvec([0.0, 0.0, turn]).apply(body_position[0])
    return ground_move(motion, turn, np.asarray(position[:2]) - turned[:2])


def mix(first: Motion, second: Motion, share: FloatArray) -> Motion:
    """Frame by frame, ``share`` (T,) of the way from ``first`` to ``second`` (same shape); residuals,
    fill flags and analog samples are the nearer operand's (analog is recorded, not blended)."""
    column = share[:, None]
    rotations = first.rotations
    if first.rotates:
        rotations = slerp(first.rotations, second.rotations, np.broadcast_to(column, first.valid.shape))
    positions = (1.0 - column[..., None]) * first.positions + column[..., None] * second.positions
    nearer_second = np.broadcast_to(column >= 0.5, first.valid.shape)
    analog = None
    if first.analog is not None and second.analog is not None:
        analog = chosen(first.analog, second.analog, share >= 0.5)
    return first.replace(
        rotations=rotations,
        positions=positions,
        valid=first.valid & second.valid,
        residual=np.where(nearer_second, second.residual, first.residual),
        filled=np.where(nearer_second, second.filled, first.filled),
        analog=analog,
    )


def operand(first: Motion, other: Motion, notes: list[str]) -> Motion:
    """``other`` checked against ``first`` and brought to its channel order and rate."""
    other = same_hierarchy(first, other)
    if rest_offsets_differ(first, other):
        notes.append(
            f"{other.name}: its rest offsets differ from {first.name}'s; the result has {first.name}'s skeleton"
        )
    if not math.isclose(other.rate_hz, first.rate_hz, rel_tol=1e-9):
        notes.append(f"{other.name}: resampled from {other.rate_hz:g} Hz to {first.rate_hz:g} Hz")
        other = resample(other, first.rate_hz)
    return _on_skeleton(first, other)


def _on_skeleton(first: Motion, other: Motion) -> Motion:
    """``other`` with ``first``'s skeleton: joints that do not translate sit at ``first``'s offsets."""
    if first.skeleton is None:
        return other
    positions = other.positions.copy()
    for index, joint in enumerate(first.skeleton.joints):
        if not joint.translates and joint.parent >= 0:
            positions[:, index] = joint.offset
    return other.replace(positions=positions, skeleton=first.skeleton, euler_orders=first.euler_orders, euler_deg=None)


def window_frames(motion: Motion, seconds_: float, what: str) -> int:
    if not math.isfinite(seconds_) or seconds_ < 0:
        raise FormatError(motion.name, f"{what} {seconds_:g} s: a window cannot be negative")
    return round(seconds_ * motion.rate_hz)


def concatenate(first: Motion, second: Motion, transition_s: float = 0.0, notes: list[str] | None = None) -> Motion:
    """``second`` after ``first``; with a transition, the last ``transition_s`` of ``first``
    blended into the first ``transition_s`` of ``second`` (the result is shorter by the window)."""
    notes = notes if notes is not None else []
    second = operand(first, second, notes)
    check_joinable(
        first.analog, first.name, second.analog, second.name, (first.analog_calibration, second.analog_calibration)
    )
    frames = window_frames(first, transition_s, "--transition")
    if frames >= first.frame_count or frames > second.frame_count:
        short = second if frames > second.frame_count else first
        raise FormatError(short.name, f"--transition {transition_s:g} s is longer than it ({short.frame_count} frames)")
    start = first.frame_count - frames
    placed = _placed_after(first, second, start)
    if frames:
        window = mix(select(first, slice(start, None)), select(placed, slice(0, frames)), window_weights(frames))
        parts = [select(first, slice(0, start)), window, select(placed, slice(frames, None))]
    else:
        parts = [first, placed]
    offset = start / first.rate_hz
    markers = list(first.markers)
    markers += [TimeMarker(m.name, m.time_s + offset) for m in second.markers]
    return _joined(parts, tuple(sorted(markers, key=lambda m: m.time_s)), first)


def _placed_after(first: Motion, second: Motion, start: int) -> Motion:
    """``second`` moved on the ground to begin at ``first``'s frame ``start`` (or one step past its
    last frame, continuing its last step, when ``start`` is its frame count)."""
    joint = body_joint(first)
    if joint is None:
        return second
    positions, rotations = body_pose(first, joint)
    reference = min(start, first.frame_count - 1)
    target = positions[reference].copy()
    if start >= first.frame_count and first.frame_count > 1:
        target += positions[-1] - positions[-2]
    axis = facing_axis(rotations[reference])
    return align(second, 0, target, float(heading(rotations[reference], axis)), axis)


def _joined(parts: list[Motion], markers: tuple[TimeMarker, ...], like: Motion) -> Motion:
    return like.replace(
        rotations=np.concatenate([p.rotations for p in parts]),
        positions=np.concatenate([p.positions for p in parts]),
        valid=np.concatenate([p.valid for p in parts]),
        residual=np.concatenate([p.residual for p in parts]),
        filled=np.concatenate([p.filled for p in parts]),
        markers=markers,
        raw_applies=False,
        analog=None if like.analog is None else joined([p.analog for p in parts if p.analog is not None]),
    )


def transition(first: Motion, second: Motion, window_s: float, notes: list[str] | None = None) -> Motion:
    """Only the window of a smooth concatenation: ``first``'s last ``window_s`` eased into
    ``second``'s first (aligned on the ground), for a scratchpad."""
    notes = notes if notes is not None else []
    second = operand(first, second, notes)
    check_joinable(
        first.analog, first.name, second.analog, second.name, (first.analog_calibration, second.analog_calibration)
    )
    frames = window_frames(first, window_s, "--window")
    if frames < 1:
        raise FormatError(first.name, f"--window {window_s:g} s holds no frame at {first.rate_hz:g} Hz")
    if frames > first.frame_count or frames > second.frame_count:
        raise FormatError(first.name, f"--window {window_s:g} s is longer than an operand")
    start = first.frame_count - frames
    placed = _placed_after(first, second, start)
    window = mix(select(first, slice(start, None)), select(placed, slice(0, frames)), window_weights(frames))
    offset = start / first.rate_hz
    span = frames / first.rate_hz
    markers = [TimeMarker(m.name, m.time_s - offset) for m in first.markers if m.time_s >= offset]
    markers += [m for m in second.markers if m.time_s < span]
    return window.replace(markers=tuple(sorted(markers, key=lambda m: m.time_s)), raw_applies=False)


def default_cycle_window_s(motion: Motion) -> float:
    """A quarter of the motion, at most half a second."""
    return min(0.5, motion.frame_count / motion.rate_hz / 4.0)


def cyclify(motion: Motion, window_s: float | None = None) -> Motion:
    """A loop: the motion's last ``window_s`` laid over its first (aligned on the ground) and eased
    into it, so its last frame runs on into its first as one more ordinary step.

    The result is shorter by the window. Poses, root height and the body's speed loop seamlessly;
    a motion that travels (a walk) still advances by one cycle's distance and turn each time round,
    as a game engine's root motion expects.
    """
    window_s = default_cycle_window_s(motion) if window_s is None else window_s
    frames = window_frames(motion, window_s, "--window")
    if frames < 1:
        raise FormatError(motion.name, f"--window {window_s:g} s holds no frame at {motion.rate_hz:g} Hz")
    length = motion.frame_count - frames
    if length <= frames:
        raise FormatError(
            motion.name,
            f"--window {window_s:g} s is too long: a loop needs over twice the window ({motion.frame_count} frames)",
        )
    tail = select(motion, slice(length, None))
    joint = body_joint(motion)
    if joint is not None:
        positions, rotations = body_pose(select(motion, slice(0, 1)), joint)
        axis = facing_axis(rotations[0])
        tail = align(tail, 0, positions[0], float(heading(rotations[0], axis)), axis)
    head = mix(tail, select(motion, slice(0, frames)), window_weights(frames))
    markers = tuple(m for m in motion.markers if m.time_s < length / motion.rate_hz)
    return _joined([head, select(motion, slice(frames, length))], markers, motion)

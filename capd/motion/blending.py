"""Blending two or more motions by weights, by skeleton parts, synchronised by time markers; no joining end to end.

Every operand is first brought to the first one's channel order and rate, and (for skeletons)
moved on the ground so its body starts where and facing the way the first's does. With
``sync``, each further operand is time-warped piecewise linearly so that its markers land on
the first operand's markers of the same name (the k-th on the k-th), running on at normal speed
outside them; the result has the first operand's length and markers. Without it, operands are
blended frame by frame and the result is as long as the shortest.

Rotations are averaged as rotations: a running slerp (each operand slerped in by its share of
the weight so far, on the hemisphere of the blend), never as Euler angles; positions by weight.
A part ``(k, JOINT)`` gives the subtree from JOINT to operand k; a joint under two parts belongs
to the nearer one; joints no part covers take the weighted blend. A root's translation follows
whoever owns the root. Residuals and fill flags are the heaviest operand's; analog channels
(recorded, never averaged) are the first's, whose timeline, skeleton and file the result keeps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from capd.errors import FormatError, UsageError
from capd.frame import FloatArray
from capd.motion.clip import Motion, select
from capd.motion.interpolate import sample, slerp
from capd.motion.joining import align, body_joint, body_pose, facing_axis, heading, operand
from capd.motion.markers import matched_times
from capd.takes.model import IntArray


def part_owners(motion: Motion, parts: Sequence[tuple[int, str]], operands: int) -> list[int | None]:
    """Per joint, the operand (0-based) whose motion it takes, or None for the weighted blend."""
    if not parts:
        return [None] * len(motion.names)
    skeleton = motion.skeleton
    if skeleton is None:
        raise FormatError(motion.name, "--part needs a skeleton (this motion's channels have no hierarchy)")
    named: dict[int, int] = {}
    for owner, joint in parts:
        if not 0 <= owner < operands:
            raise UsageError(f"--part {owner + 1}:{joint}: there are only {operands} operands")
        if joint not in motion.names:
            raise FormatError(motion.name, f"has no joint {joint!r} (--part {owner + 1}:{joint})")
        named[motion.names.index(joint)] = owner
    owners: list[int | None] = []
    for index, item in enumerate(skeleton.joints):
        inherited = owners[item.parent] if item.parent >= 0 else None
        owners.append(named.get(index, inherited))
    return owners


def blend(
    motions: Sequence[Motion],
    weights: Sequence[float] | None = None,
    parts: Sequence[tuple[int, str]] = (),
    sync: bool = False,
    notes: list[str] | None = None,
) -> Motion:
    """The blend of ``motions`` (see the module's docstring); ``parts`` operands are 0-based."""
    if not motions:
        raise UsageError("blend needs at least one motion")
    notes = notes if notes is not None else []
    first = motions[0]
    weights = [1.0] * len(motions) if weights is None else list(weights)
    if len(weights) != len(motions):
        raise UsageError(f"--weights: {len(weights)} weights for {len(motions)} motions")
    if any(not math.isfinite(w) or w < 0 for w in weights) or sum(weights) <= 0:
        raise UsageError("--weights: weights must be 0 or more, and not all 0")
    owners = part_owners(first, parts, len(motions))
    others = [operand(first, other, notes) for other in motions[1:]]
    if sync:
        others = [_synchronised(first, other) for other in others]
    length = min(m.frame_count for m in [first, *others])
    if length < first.frame_count:
        notes.append(f"the blend is {length} frames long, as its shortest operand")
    operands = [select(first, slice(0, length))] + [_started_like(first, select(o, slice(0, length))) for o in others]
    rotations = np.empty_like(operands[0].rotations)
    positions = np.empty_like(operands[0].positions)
    for joint, owner in enumerate(owners):
        if owner is not None:
            rotations[:, joint] = operands[owner].rotations[:, joint]
            positions[:, joint] = operands[owner].positions[:, joint]
    free_joints = [joint for joint, owner in enumerate(owners) if owner is None]
    if len(free_joints) == len(owners):
        rotations, positions = _weighted(operands, weights, slice(None), first.rotates)
    elif free_joints:
        free = np.array(free_joints, dtype=np.intp)
        rotations[:, free], positions[:, free] = _weighted(operands, weights, free, first.rotates)
    valid = np.logical_and.reduce([o.valid for o in operands])
    heaviest = operands[int(np.argmax(weights))]
    markers = tuple(m for m in first.markers if m.time_s <= (length - 1) / first.rate_hz + 1e-9)
    return first.replace(
        rotations=rotations,
        positions=positions,
        valid=valid,
        residual=heaviest.residual,
        filled=heaviest.filled,
        markers=markers,
        raw_applies=False,
        analog=operands[0].analog,
    )


def _weighted(
    operands: Sequence[Motion], weights: Sequence[float], joints: slice | IntArray, rotates: bool
) -> tuple[FloatArray, FloatArray]:
    """The weighted blend of ``joints``' rotations (a running slerp) and positions."""
    rotations = operands[0].rotations[:, joints]
    positions = operands[0].positions[:, joints] * weights[0]
    so_far = weights[0]
    for other, weight in zip(operands[1:], weights[1:], strict=True):
        so_far += weight
        if weight > 0:
            if so_far == weight:
                rotations = other.rotations[:, joints]
            elif rotates:
                rotations = slerp(rotations, other.rotations[:, joints], np.full(rotations.shape[:2], weight / so_far))
            positions = positions + other.positions[:, joints] * weight
    return rotations, positions / so_far


def _started_like(first: Motion, other: Motion) -> Motion:
    """``other`` moved on the ground so its body starts where and facing the way ``first``'s does."""
    joint = body_joint(first)
    if joint is None:
        return other
    positions, rotations = body_pose(select(first, slice(0, 1)), joint)
    axis = facing_axis(rotations[0])
    return align(other, 0, positions[0], float(heading(rotations[0], axis)), axis)


def _synchronised(first: Motion, other: Motion) -> Motion:
    """``other`` re-timed onto ``first``'s timeline so their matched markers coincide."""
    pairs = matched_times(first, other)
    reference = np.array([p[0] for p in pairs])
    theirs = np.array([p[1] for p in pairs])
    end = first.duration_s
    knots_out = np.concatenate([[min(0.0, reference[0])], reference, [max(end, reference[-1])]])
    knots_in = np.concatenate(
        [[theirs[0] - (reference[0] - knots_out[0])], theirs, [theirs[-1] + (knots_out[-1] - reference[-1])]]
    )
    times = first.times_s()
    synced = sample(other, np.interp(times, knots_out, knots_in))
    return synced.replace(markers=first.markers)

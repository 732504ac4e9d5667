"""Operations on a motion's timeline: cut, resample and warp (Witkin & Popović keys and displacements); no filtering.

Times are seconds from the first frame, or whole frames written ``"120f"``. A cut keeps the
frames whose times fall in ``[from, to)``, so consecutive cuts concatenate back into the whole.
A warp's keys say "the pose at SRC appears at DST": the warp is piecewise linear through them,
from (0, 0) unless a key says where time 0 goes, and runs on at normal speed after the last key.
Displacement keys add a rotation or a translation to a joint's curve at output times, blended
smoothly in and out (a shape-preserving cubic through zero at both ends of the motion and the
keys). Markers move with every operation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.spatial.transform import Rotation

from capd.errors import FormatError, UsageError
from capd.frame import FloatArray
from capd.motion.clip import TIME_TOLERANCE_S, Motion, select
from capd.motion.interpolate import sample
from capd.takes.model import TimeMarker

FRAME_TOLERANCE = 0.01  # times within a hundredth of a frame of one are on it
TimeValue = float | str
"""Seconds (a number, or text such as ``"1.5"``), or whole frames as text with an ``f`` suffix (``"120f"``)."""


def seconds(motion: Motion, value: TimeValue, what: str) -> float:
    """``value`` in seconds on ``motion``'s timeline; UsageError when it is not a time."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        result = float(value)
    else:
        text = str(value).strip().lower()
        try:
            if text.endswith("f"):
                frames = int(text[:-1])
                result = frames / motion.rate_hz
            else:
                result = float(text.removesuffix("s"))
        except ValueError:
            raise UsageError(f"{what} {value!r}: expected seconds (1.5) or frames (120f)") from None
    if not math.isfinite(result):
        raise UsageError(f"{what} {value!r} is not a time")
    return result


def cut(motion: Motion, start: TimeValue = 0.0, end: TimeValue | None = None) -> Motion:
    """The frames with times in ``[start, end)`` (``end`` None: to the last frame), markers moved."""
    begin_s = seconds(motion, start, "--from")
    end_s = motion.frame_count / motion.rate_hz if end is None else seconds(motion, end, "--to")
    span = motion.frame_count / motion.rate_hz  # the end of the last frame's interval
    if begin_s < -TIME_TOLERANCE_S or begin_s > motion.duration_s + TIME_TOLERANCE_S:
        raise FormatError(motion.name, f"--from {begin_s:g} s is outside the motion (0 to {motion.duration_s:g} s)")
    if end_s > span + TIME_TOLERANCE_S:
        raise FormatError(motion.name, f"--to {end_s:g} s is after the motion's end ({span:g} s)")
    first = math.ceil(begin_s * motion.rate_hz - FRAME_TOLERANCE)
    stop = math.ceil(end_s * motion.rate_hz - FRAME_TOLERANCE)
    if stop <= first:
        raise FormatError(motion.name, f"--from {begin_s:g} s to {end_s:g} s holds no frame")
    picked = select(motion, slice(first, stop))
    offset = first / motion.rate_hz
    markers = tuple(
        TimeMarker(m.name, m.time_s - offset)
        for m in motion.markers
        if offset - TIME_TOLERANCE_S <= m.time_s < stop / motion.rate_hz - TIME_TOLERANCE_S
    )
    return picked.replace(markers=markers, raw_first=motion.raw_first + first)


def resample(motion: Motion, rate_hz: float) -> Motion:
    """The motion at ``rate_hz`` over the same span (rotations slerped, positions linear, analog
    channels at the same rate when it is a whole multiple of ``rate_hz``, see ``capd.motion.analog``)."""
    if not math.isfinite(rate_hz) or rate_hz <= 0:
        raise UsageError(f"--rate {rate_hz:g}: a rate must be a positive number of frames per second")
    count = math.floor(motion.duration_s * rate_hz + FRAME_TOLERANCE) + 1
    resampled = sample(motion, np.arange(count) / rate_hz, rate_hz)
    return resampled.replace(rate_hz=float(rate_hz), raw_applies=False)


@dataclass(frozen=True)
class Displacement:
    """At output time ``time_s``, ``joint`` turned by ``rotate_deg`` (a rotation vector, degrees,
    about its parent's axes) and/or moved by ``move_m`` (metres, in its parent's frame). Turns and
    moves are separate curves: a key of one leaves the other free."""

    joint: str
    time_s: float
    rotate_deg: tuple[float, float, float] | None = None
    move_m: tuple[float, float, float] | None = None


def warp_knots(motion: Motion, keys: Sequence[tuple[float, float]]) -> tuple[FloatArray, FloatArray]:
    """Source and output times of the warp's corners, from the first frame to the last."""
    ordered = sorted(keys)
    for source, target in ordered:
        if source < -TIME_TOLERANCE_S or source > motion.duration_s + TIME_TOLERANCE_S:
            raise FormatError(
                motion.name,
                f"--key {source:g}:{target:g}: {source:g} s is outside the motion (0 to {motion.duration_s:g} s)",
            )
        if target < 0:
            raise UsageError(f"--key {source:g}:{target:g}: a time cannot move before 0")
    sources = [s for s, _ in ordered]
    targets = [t for _, t in ordered]
    if not sources or sources[0] > TIME_TOLERANCE_S:
        sources.insert(0, 0.0)
        targets.insert(0, 0.0)
    if sources[-1] < motion.duration_s - TIME_TOLERANCE_S:
        targets.append(targets[-1] + motion.duration_s - sources[-1])
        sources.append(motion.duration_s)
    if np.any(np.diff(sources) <= 0) or np.any(np.diff(targets) <= 0):
        raise UsageError("--key: keys must keep time's order (each later source to a later time)")
    return np.asarray(sources), np.asarray(targets)


def warp(motion: Motion, keys: Sequence[tuple[float, float]], displacements: Sequence[Displacement] = ()) -> Motion:
    """The motion re-timed so the pose at each key's source time appears at its target time,
    then displaced where ``displacements`` say."""
    sources, targets = warp_knots(motion, keys)
    count = math.floor(targets[-1] * motion.rate_hz + FRAME_TOLERANCE) + 1
    output_times = np.arange(count) / motion.rate_hz

    def source_time(t: FloatArray) -> FloatArray:  # on at normal speed after the last key
        mapped: FloatArray = np.interp(t, targets, sources) + np.maximum(t - targets[-1], 0.0)
        return mapped

    warped = sample(motion, source_time(output_times), source_time=source_time)
    markers = tuple(TimeMarker(m.name, float(np.interp(m.time_s, sources, targets))) for m in motion.markers)
    warped = warped.replace(markers=markers, raw_applies=False)
    return displace(warped, displacements) if displacements else warped


def displace(motion: Motion, displacements: Sequence[Displacement]) -> Motion:
    """Each joint's keyed displacements added to its curves, eased in from and out to zero."""
    by_joint: dict[str, list[Displacement]] = {}
    for item in displacements:
        if item.joint not in motion.names:
            raise FormatError(motion.name, f"has no joint or channel {item.joint!r} (displacement key)")
        if item.time_s < -TIME_TOLERANCE_S or item.time_s > motion.duration_s + TIME_TOLERANCE_S:
            raise FormatError(
                motion.name,
                f"displacing {item.joint} at {item.time_s:g} s is outside the motion (0 to {motion.duration_s:g} s)",
            )
        by_joint.setdefault(item.joint, []).append(item)
    rotations = motion.rotations.copy()
    positions = motion.positions.copy()
    times = motion.times_s()
    for joint, items in by_joint.items():
        index = motion.names.index(joint)
        turns = [(i.time_s, i.rotate_deg) for i in items if i.rotate_deg is not None]
        moves = [(i.time_s, i.move_m) for i in items if i.move_m is not None]
        if turns and motion.rotates:
            curve = _displacement_curve(joint, turns, motion.duration_s, times)
            offsets = Rotation.from_rotvec(np.radians(curve))
            rotations[:, index] = (offsets * Rotation.from_quat(rotations[:, index])).as_quat()
        if moves:
            positions[:, index] += _displacement_curve(joint, moves, motion.duration_s, times)
    return motion.replace(rotations=rotations, positions=positions)


def _displacement_curve(
    joint: str, keys: Sequence[tuple[float, tuple[float, float, float]]], duration_s: float, times: FloatArray
) -> FloatArray:
    """(T, 3) through the keys, zero at both ends of the motion unless keyed there."""
    keyed = {round(time_s, 9): value for time_s, value in keys}
    if len(keyed) != len(keys):
        raise UsageError(f"two displacement keys of {joint} at one time")
    if min(keyed) > TIME_TOLERANCE_S:
        keyed[0.0] = (0.0, 0.0, 0.0)
    if max(keyed) < duration_s - TIME_TOLERANCE_S:
        keyed[duration_s] = (0.0, 0.0, 0.0)
    knots = sorted(keyed)
    values = np.array([keyed[k] for k in knots])
    if len(knots) == 1:
        return np.broadcast_to(values[0], (len(times), 3)).copy()
    curve: FloatArray = PchipInterpolator(np.asarray(knots), values, axis=0)(times)
    return curve

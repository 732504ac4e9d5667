"""The motion type the library's operations share, and its conversion to and from takes; no operations, no files.

A ``Motion`` is N channels sampled at one rate: each channel a rotation curve and a position
curve with a validity mask, plus the motion's time markers. With a skeleton the channels are its
joints, rotations local to the parent and positions each joint's translation in its parent's
frame (so a rigid move of the roots moves the whole body); without one they are a take's
channels (sensors, markers) in capd's global frame, and marker channels carry no rotation.
Frame ``k`` is at ``k / rate_hz`` seconds.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from capd.errors import FormatError
from capd.formats.c3d import Analog, analog_calibration
from capd.formats.c3d_params import Parameters
from capd.formats.c3d_take import ANALOG_DEVICE, analog_layout, analog_records, take_analog
from capd.frame import BoolArray, FloatArray
from capd.motion.analog import frame_rows
from capd.processing.rotations import euler_from_matrices
from capd.takes.joints import Skeleton
from capd.takes.model import FrameBlock, JointBlock, RawRecord, TakeData, TimeMarker, regular_times_ns
from capd.takes.motion import JointMotion, motion_to_take

_PLACEHOLDER_ORDER = "ZXY"  # Euler order computed for joints without rotation channels (never written)
_RATE_DIGITS = 2e-6  # the relative precision of a frame time written with six digits
TIME_TOLERANCE_S = 1e-9  # times this close to a frame's time are that frame


@dataclass(frozen=True)
class Motion:
    """Channels' rotation (T, N, 4) and position (T, N, 3) curves at ``rate_hz``, and markers.

    ``name`` is where the motion came from (a file, a recipe node), for messages. ``euler_deg``
    is kept only by operations that pick frames unchanged (so a cut BVH keeps every digit);
    others drop it and it is computed again on the way out. ``residual`` and ``filled`` are the
    take's per-sample residuals and fill flags, carried to the nearest output frame.
    ``analog`` is a C3D's analog channels (``capd.motion.analog``), which every operation carries
    with the frames, and ``analog_calibration`` their (2, C) offsets and gains as the file says.
    ``raw_applies`` says whether the take's other raw records (device bytes) still line up with
    the frames, from its frame ``raw_first`` on (a cut moves it): operations that change the
    timeline clear it.
    """

    name: str
    names: tuple[str, ...]
    rate_hz: float
    rotations: FloatArray
    positions: FloatArray
    valid: BoolArray
    residual: FloatArray
    filled: BoolArray
    markers: tuple[TimeMarker, ...] = ()
    skeleton: Skeleton | None = None
    euler_orders: tuple[str, ...] = ()
    euler_deg: FloatArray | None = None
    rotates: bool = True
    raw_applies: bool = True
    raw_first: int = 0
    analog: Analog | None = None
    analog_calibration: FloatArray | None = None

    @property
    def frame_count(self) -> int:
        return int(self.rotations.shape[0])

    @property
    def duration_s(self) -> float:
        """Time of the last frame (0 for a single frame)."""
        return max(self.frame_count - 1, 0) / self.rate_hz

    def times_s(self) -> FloatArray:
        return np.arange(self.frame_count) / self.rate_hz

    def replace(self, **changes: Any) -> Motion:
        """A copy with some fields replaced; changing the curves drops the stored Euler angles."""
        if "rotations" in changes and "euler_deg" not in changes:
            changes["euler_deg"] = None
        return dataclasses.replace(self, **changes)

    def roots(self) -> list[int]:
        """Indices of the channels a rigid move of the whole motion changes (a skeleton's roots, or all)."""
        if self.skeleton is None:
            return list(range(len(self.names)))
        return [i for i, joint in enumerate(self.skeleton.joints) if joint.parent < 0]


def select(motion: Motion, rows: slice | np.ndarray[Any, Any]) -> Motion:
    """The frames at ``rows``, unchanged, with their analog samples (markers are the caller's to move)."""
    return dataclasses.replace(
        motion,
        rotations=motion.rotations[rows],
        positions=motion.positions[rows],
        valid=motion.valid[rows],
        residual=motion.residual[rows],
        filled=motion.filled[rows],
        euler_deg=None if motion.euler_deg is None else motion.euler_deg[rows],
        analog=None if motion.analog is None else frame_rows(motion.analog, rows, motion.frame_count),
    )


def same_hierarchy(first: Motion, other: Motion) -> Motion:
    """``other`` with its channels in ``first``'s order; FormatError naming the joints that differ.

    Joint motions must have the same joints with the same parents; channel motions the same
    channel names; a joint motion does not mix with a channel motion.
    """
    if (first.skeleton is None) != (other.skeleton is None):
        kinds = {True: "channels without a skeleton", False: "a skeleton's joints"}
        raise FormatError(
            other.name,
            f"holds {kinds[other.skeleton is None]}, {first.name} {kinds[first.skeleton is None]}: they do not combine",
        )
    only_first = [n for n in first.names if n not in other.names]
    only_other = [n for n in other.names if n not in first.names]
    problems = []
    if only_first:
        problems.append(f"lacks {_listed(only_first)}")
    if only_other:
        problems.append(f"has {_listed(only_other)} that {first.name} lacks")
    if not problems and first.skeleton is not None and other.skeleton is not None:
        parent_first = {j.name: _parent_name(first.skeleton, j.parent) for j in first.skeleton.joints}
        parent_other = {j.name: _parent_name(other.skeleton, j.parent) for j in other.skeleton.joints}
        moved = [n for n in first.names if parent_first[n] != parent_other[n]]
        if moved:
            shown = ", ".join(
                f"{n} (under {parent_other[n] or 'nothing'}, not {parent_first[n] or 'nothing'})" for n in moved
            )
            problems.append(f"has joints under other parents: {shown}")
    if problems:
        raise FormatError(other.name, f"its hierarchy differs from {first.name}'s: " + "; ".join(problems))
    if other.names == first.names:
        return other
    order = np.array([other.names.index(n) for n in first.names])
    return dataclasses.replace(
        other,
        names=first.names,
        rotations=other.rotations[:, order],
        positions=other.positions[:, order],
        valid=other.valid[:, order],
        residual=other.residual[:, order],
        filled=other.filled[:, order],
        skeleton=first.skeleton,
        euler_orders=tuple(other.euler_orders[i] for i in order) if other.euler_orders else (),
        euler_deg=None if other.euler_deg is None else other.euler_deg[:, order],
    )


def _listed(names: list[str], shown: int = 8) -> str:
    more = f" and {len(names) - shown} more" if len(names) > shown else ""
    return ", ".join(names[:shown]) + more


def _parent_name(skeleton: Skeleton, parent: int) -> str:
    return "" if parent < 0 else skeleton.joints[parent].name


def rest_offsets_differ(first: Motion, other: Motion) -> bool:
    """Whether ``other``'s rest offsets differ from ``first``'s (the result takes ``first``'s)."""
    if first.skeleton is None or other.skeleton is None:
        return False
    mine = np.array([j.offset for j in first.skeleton.joints])
    theirs = np.array([j.offset for j in other.skeleton.joints])
    return bool(mine.shape != theirs.shape or not np.allclose(mine, theirs, atol=1e-6))


def from_take(data: TakeData, name: str) -> Motion:
    """The motion of a take: its skeleton's joints when it has them, else its channels."""
    header, frames = data.header, data.frames
    rate = header.rate_hz
    if not rate:
        times = frames.t_host_ns
        if len(times) < 2 or np.median(np.diff(times)) <= 0:
            raise FormatError(name, "has no frame rate and too few frames to measure one")
        rate = float(1e9 / np.median(np.diff(times)))
    if len(frames) == 0:
        raise FormatError(name, "has no frames")
    rate = stated_rate(rate)
    markers = tuple(sorted(header.markers, key=lambda m: m.time_s))
    analog = take_analog(data, [])  # a take whose analog does not fit its frames is told of when written
    calibration = None
    carried = header.source.get("c3d") or {}
    if analog is not None and carried.get("parameters"):
        parameters = Parameters.from_json(carried["parameters"])
        calibration = np.stack(analog_calibration(parameters, analog.channel_count))
    joints = frames.joints
    if header.skeleton is not None and joints is not None:
        skeleton = header.skeleton
        if joints.names != skeleton.names:
            raise FormatError(name, "its joint frames do not match its skeleton")
        count = len(skeleton)
        return Motion(
            name=name,
            names=tuple(skeleton.names),
            rate_hz=rate,
            rotations=np.asarray(joints.local_rotations, dtype=np.float64),
            positions=skeleton.local_translations(joints.positions, joints.global_rotations),
            valid=np.asarray(joints.valid, dtype=bool),
            residual=np.zeros((len(frames), count)),
            filled=np.zeros((len(frames), count), dtype=bool),
            markers=markers,
            skeleton=skeleton,
            euler_orders=tuple(joints.euler_orders),
            euler_deg=np.asarray(joints.euler_deg, dtype=np.float64),
            analog=analog,
            analog_calibration=calibration,
        )
    return Motion(
        name=name,
        names=tuple(header.layout.names),
        rate_hz=rate,
        rotations=np.asarray(frames.rotations, dtype=np.float64),
        positions=np.asarray(frames.positions, dtype=np.float64),
        valid=np.asarray(frames.valid, dtype=bool),
        residual=np.asarray(frames.residual, dtype=np.float64),
        filled=np.asarray(frames.filled, dtype=bool),
        markers=markers,
        rotates=header.has_rotations,
        analog=analog,
        analog_calibration=calibration,
    )


def stated_rate(rate_hz: float) -> float:
    """``rate_hz`` to the millihertz when its file could not say it more exactly: a BVH frame time
    of 0.0333333 s is 30 Hz, not 30.00003 Hz (frame times carry six or seven digits)."""
    rounded = round(rate_hz, 3)
    return rounded if abs(rate_hz - rounded) <= _RATE_DIGITS * rate_hz else rate_hz


def euler_angles(motion: Motion) -> FloatArray:
    """(T, J, 3) degrees in each joint's Euler order, continuous over time (stored ones if kept)."""
    if motion.euler_deg is not None:
        return motion.euler_deg
    frames, joints = motion.rotations.shape[:2]
    orders = [order or _PLACEHOLDER_ORDER for order in motion.euler_orders]
    matrices = Rotation.from_quat(motion.rotations.reshape(-1, 4)).as_matrix().reshape(frames, joints, 3, 3)
    angles = euler_from_matrices(matrices, np.ones((frames, joints), dtype=bool), orders)
    empty = [i for i, order in enumerate(motion.euler_orders) if not order]
    angles[:, empty] = 0.0
    return angles


def to_take(motion: Motion, template: TakeData) -> TakeData:
    """A take of ``motion`` shaped like ``template`` (the take it came from: rig, source, meta),
    with its analog channels, and ``template``'s other raw records when they still line up with the frames."""
    header = template.header
    source = dict(header.source)
    if motion.analog is not None and isinstance(source.get("c3d"), dict):
        source["c3d"] = {**source["c3d"], "analog": analog_layout(motion.analog)}
    if source.get("format") == "c3d" and motion.raw_applies and motion.raw_first:
        # a cut C3D keeps its frames' numbers, so its events' times and frames match the trial's
        source["first_frame"] = int(source.get("first_frame", 1)) + motion.raw_first
    if "frame_time_s" in source:
        source["frame_time_s"] = 1.0 / motion.rate_hz
    if motion.skeleton is not None:
        joint_motion = JointMotion(
            motion.skeleton,
            motion.rate_hz,
            motion.rotations,
            motion.positions,
            euler_angles(motion),
            list(motion.euler_orders),
        )
        made = motion_to_take(joint_motion, header.layout.name, source, header.host_start_ns)
        made.frames.valid = motion.valid.copy()
        joints = made.frames.joints
        assert joints is not None  # motion_to_take always makes joint frames
        made.frames.joints = JointBlock(
            joints.names,
            joints.euler_orders,
            joints.positions,
            joints.local_rotations,
            joints.global_rotations,
            joints.euler_deg,
            motion.valid.copy(),
        )
        frames = made.frames
        layout = made.header.layout
    else:
        frames = FrameBlock.of_size(motion.frame_count, len(motion.names))
        frames.t_host_ns = regular_times_ns(header.host_start_ns, motion.frame_count, motion.rate_hz)
        frames.positions = motion.positions
        frames.rotations = motion.rotations
        frames.valid = motion.valid
        frames.residual = motion.residual
        frames.filled = motion.filled
        layout = header.layout
    first_seq = int(template.frames.seq[0]) if len(template.frames) else 0
    frames.seq = np.arange(motion.frame_count, dtype=np.int64) + first_seq
    made_header = dataclasses.replace(
        header,
        layout=layout,
        rate_hz=motion.rate_hz,
        skeleton=motion.skeleton,
        source=source,
        markers=list(motion.markers),
    )
    raw = _device_records(motion, template) if motion.raw_applies else []
    if motion.analog is not None:
        raw += analog_records(motion.analog, frames.t_host_ns)
    return TakeData(made_header, frames, raw)


def _device_records(motion: Motion, template: TakeData) -> list[RawRecord]:
    """``template``'s raw records (not analog) of the frames ``motion`` kept, moved with them:
    from frame ``raw_first``'s time to the next kept frame's (all before the first frame, or after
    the last, when the motion starts or ends with the take)."""
    times = template.frames.t_host_ns
    first, stop = motion.raw_first, motion.raw_first + motion.frame_count
    if stop > len(times):
        return []
    begin = int(times[first]) if first > 0 else None
    end = int(times[stop]) if stop < len(times) else None
    shift = int(times[0]) - int(times[first]) if len(times) else 0
    return [
        dataclasses.replace(record, t_host_ns=record.t_host_ns + shift)
        for record in template.raw
        if record.device != ANALOG_DEVICE
        and (begin is None or record.t_host_ns >= begin)
        and (end is None or record.t_host_ns < end)
    ]

"""What a take holds, in memory: its header, blocks of frames as arrays, raw device bytes; no file I/O.

A ``FrameBlock`` is K consecutive frames structure-of-arrays (one frames chunk on disk, or a
whole take after conversion); ``TakeData`` is a header plus one block and the raw bytes, the form
every converter reads and writes.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from capd import __version__
from capd.frame import BoolArray, Channel, ChannelKind, FloatArray, Frame, JointFrame, RigLayout
from capd.takes.joints import Skeleton

IntArray = npt.NDArray[np.int64]
ProgressCallback = Callable[[int, int], None]
"""Told ``(done, total)`` frames as a long conversion goes on."""

NO_TIME = np.iinfo(np.int64).min  # stands for ``None`` in arrays of optional times


@dataclass(frozen=True)
class TimeMarker:
    """A named instant of a motion (a heel strike, a punch's contact), in seconds from its first frame.

    Names repeat (every left heel strike is ``LeftFootStrike``); markers are kept in time order.
    """

    name: str
    time_s: float


@dataclass
class TakeHeader:
    """Everything a take says about itself before its first frame.

    ``host_start_ns`` is the monotonic clock when recording began and ``wall_start_ns`` the wall
    clock at the same instant, so frame times map to dates. ``source`` says where a converted
    take came from (format, units and axes of the file) so an export can go back the same way.
    """

    layout: RigLayout
    rate_hz: float | None
    host_start_ns: int
    wall_start_ns: int
    timecode: str | None = None
    devices: list[dict[str, Any]] = field(default_factory=list)
    sdf: str | None = None
    skeleton: Skeleton | None = None
    source: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    markers: list[TimeMarker] = field(default_factory=list)
    capd_version: str = __version__

    @property
    def has_rotations(self) -> bool:
        """Whether any channel carries an orientation (only markers do not)."""
        return any(channel.kind is not ChannelKind.MARKER for channel in self.layout.channels)

    def to_json(self) -> dict[str, Any]:
        return {
            "format": "capd-take",
            "capd_version": self.capd_version,
            "rig": self.layout.name,
            "channels": [
                {"name": c.name, "kind": c.kind.value, "device": c.device, "device_channel": c.device_channel}
                for c in self.layout.channels
            ],
            "rate_hz": self.rate_hz,
            "units": {"length": "m", "time": "ns", "angle": "deg (euler), quaternion x y z w"},
            "axes": "right-handed, Z up",
            "clock": {"host_start_ns": self.host_start_ns, "wall_start_ns": self.wall_start_ns},
            "timecode": self.timecode,
            "devices": self.devices,
            "sdf": self.sdf,
            "skeleton": None if self.skeleton is None else self.skeleton.to_json(),
            "source": self.source,
            "meta": self.meta,
            "markers": [{"name": m.name, "time_s": m.time_s} for m in self.markers],
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> TakeHeader:
        """The inverse of ``to_json``; KeyError/ValueError/TypeError when something is missing."""
        if data.get("format") != "capd-take":
            raise ValueError("header does not say format = capd-take")
        channels = [
            Channel(str(c["name"]), ChannelKind(c["kind"]), str(c["device"]), int(c["device_channel"]))
            for c in data["channels"]
        ]
        skeleton = data.get("skeleton")
        rate = data.get("rate_hz")
        return cls(
            layout=RigLayout(str(data["rig"]), channels),
            rate_hz=None if rate is None else float(rate),
            host_start_ns=int(data["clock"]["host_start_ns"]),
            wall_start_ns=int(data["clock"]["wall_start_ns"]),
            timecode=data.get("timecode"),
            devices=list(data.get("devices") or []),
            sdf=data.get("sdf"),
            skeleton=None if skeleton is None else Skeleton.from_json(skeleton),
            source=dict(data.get("source") or {}),
            meta=dict(data.get("meta") or {}),
            markers=[TimeMarker(str(m["name"]), float(m["time_s"])) for m in data.get("markers") or []],
            capd_version=str(data.get("capd_version", "")),
        )


@dataclass
class JointBlock:
    """The joints of K frames: positions (K, J, 3), rotations (K, J, 4), euler (K, J, 3), valid."""

    names: list[str]
    euler_orders: list[str]
    positions: FloatArray
    local_rotations: FloatArray
    global_rotations: FloatArray
    euler_deg: FloatArray
    valid: BoolArray

    def frame(self, k: int) -> JointFrame:
        return JointFrame(
            names=self.names,
            positions=self.positions[k],
            local_rotations=self.local_rotations[k],
            global_rotations=self.global_rotations[k],
            euler_deg=self.euler_deg[k],
            euler_orders=self.euler_orders,
            valid=self.valid[k],
        )

    @classmethod
    def from_frames(cls, joints: Sequence[JointFrame]) -> JointBlock:
        first = joints[0]
        return cls(
            names=list(first.names),
            euler_orders=list(first.euler_orders),
            positions=np.stack([j.positions for j in joints]),
            local_rotations=np.stack([j.local_rotations for j in joints]),
            global_rotations=np.stack([j.global_rotations for j in joints]),
            euler_deg=np.stack([j.euler_deg for j in joints]),
            valid=np.stack([j.valid for j in joints]).astype(bool),
        )

    @classmethod
    def missing(cls, names: list[str], euler_orders: list[str], frame_count: int) -> JointBlock:
        """``frame_count`` frames in which no joint is known (frames recorded before a solve)."""
        joints = len(names)
        identity = np.zeros((frame_count, joints, 4))
        identity[..., 3] = 1.0
        return cls(
            names,
            euler_orders,
            np.zeros((frame_count, joints, 3)),
            identity,
            identity.copy(),
            np.zeros((frame_count, joints, 3)),
            np.zeros((frame_count, joints), dtype=bool),
        )

    def select(self, rows: slice | IntArray) -> JointBlock:
        return JointBlock(
            self.names,
            self.euler_orders,
            self.positions[rows],
            self.local_rotations[rows],
            self.global_rotations[rows],
            self.euler_deg[rows],
            self.valid[rows],
        )


@dataclass
class FrameBlock:
    """K consecutive frames of one rig as arrays; optional parts are None when no frame has them."""

    seq: IntArray
    t_host_ns: IntArray
    positions: FloatArray
    rotations: FloatArray
    valid: BoolArray
    filled: BoolArray
    residual: FloatArray
    t_device_ns: IntArray | None = None
    t_last_byte_ns: IntArray | None = None
    timecodes: list[str | None] | None = None
    joints: JointBlock | None = None
    unlabelled: list[FloatArray | None] | None = None

    def __len__(self) -> int:
        return int(self.seq.shape[0])

    @property
    def channel_count(self) -> int:
        return int(self.valid.shape[1])

    def frame(self, k: int) -> Frame:
        """Frame ``k`` of the block, with its own copies of the arrays."""
        device = None if self.t_device_ns is None else int(self.t_device_ns[k])
        last_byte = None if self.t_last_byte_ns is None else int(self.t_last_byte_ns[k])
        unlabelled = None if self.unlabelled is None else self.unlabelled[k]
        return Frame(
            seq=int(self.seq[k]),
            t_host_ns=int(self.t_host_ns[k]),
            positions=self.positions[k].copy(),
            rotations=self.rotations[k].copy(),
            valid=self.valid[k].copy(),
            filled=self.filled[k].copy(),
            residual=self.residual[k].copy(),
            t_device_ns=None if device == NO_TIME else device,
            t_last_byte_ns=None if last_byte == NO_TIME else last_byte,
            timecode=None if self.timecodes is None else self.timecodes[k],
            joints=None if self.joints is None else self.joints.frame(k),
            unlabelled=None if unlabelled is None else unlabelled.copy(),
        )

    def frames(self) -> Iterator[Frame]:
        for k in range(len(self)):
            yield self.frame(k)

    @classmethod
    def from_frames(cls, frames: Sequence[Frame]) -> FrameBlock:
        """One block from frames that share a channel count and joint layout."""

        def optional_times(values: list[int | None]) -> IntArray | None:
            if all(v is None for v in values):
                return None
            return np.array([NO_TIME if v is None else v for v in values], dtype=np.int64)

        joints = [f.joints for f in frames]
        present_joints = [j for j in joints if j is not None]
        if present_joints and len(present_joints) != len(joints):
            raise ValueError("a block's frames must all have joints or none")
        timecodes = [f.timecode for f in frames]
        unlabelled = [f.unlabelled for f in frames]
        return cls(
            seq=np.array([f.seq for f in frames], dtype=np.int64),
            t_host_ns=np.array([f.t_host_ns for f in frames], dtype=np.int64),
            positions=np.stack([f.positions for f in frames]).astype(np.float64),
            rotations=np.stack([f.rotations for f in frames]).astype(np.float64),
            valid=np.stack([f.valid for f in frames]).astype(bool),
            filled=np.stack([f.filled for f in frames]).astype(bool),
            residual=np.stack([f.residual for f in frames]).astype(np.float64),
            t_device_ns=optional_times([f.t_device_ns for f in frames]),
            t_last_byte_ns=optional_times([f.t_last_byte_ns for f in frames]),
            timecodes=None if all(t is None for t in timecodes) else timecodes,
            joints=JointBlock.from_frames(present_joints) if present_joints else None,
            unlabelled=None if all(u is None for u in unlabelled) else unlabelled,
        )

    def select(self, rows: slice | IntArray) -> FrameBlock:
        """The frames at ``rows`` (a slice or an index array) as a new block."""
        picked = np.arange(len(self))[rows]

        def pick(array: Any) -> Any:
            return None if array is None else array[rows]

        return FrameBlock(
            seq=self.seq[rows],
            t_host_ns=self.t_host_ns[rows],
            positions=self.positions[rows],
            rotations=self.rotations[rows],
            valid=self.valid[rows],
            filled=self.filled[rows],
            residual=self.residual[rows],
            t_device_ns=pick(self.t_device_ns),
            t_last_byte_ns=pick(self.t_last_byte_ns),
            timecodes=None if self.timecodes is None else [self.timecodes[k] for k in picked],
            joints=None if self.joints is None else self.joints.select(rows),
            unlabelled=None if self.unlabelled is None else [self.unlabelled[k] for k in picked],
        )

    @classmethod
    def concatenate(cls, blocks: Sequence[FrameBlock], channel_count: int) -> FrameBlock:
        """All ``blocks`` as one; an empty block of ``channel_count`` channels when there are none."""
        if not blocks:
            return cls.empty(channel_count)
        if len(blocks) == 1:
            return blocks[0]

        def joined_times(name: str) -> IntArray | None:
            arrays = [getattr(b, name) for b in blocks]
            if all(a is None for a in arrays):
                return None
            return np.concatenate(
                [np.full(len(b), NO_TIME) if a is None else a for a, b in zip(arrays, blocks, strict=True)]
            )

        def joined_list(name: str) -> Any:
            lists = [getattr(b, name) for b in blocks]
            if all(item is None for item in lists):
                return None
            return [v for item, b in zip(lists, blocks, strict=True) for v in (item or [None] * len(b))]

        present = [b.joints for b in blocks if b.joints is not None]
        joints = None
        if present:
            names, orders = present[0].names, present[0].euler_orders
            if any(j.names != names for j in present):
                raise ValueError("blocks disagree on their joints")
            parts = [b.joints or JointBlock.missing(names, orders, len(b)) for b in blocks]
            joints = JointBlock(
                names,
                orders,
                np.concatenate([j.positions for j in parts]),
                np.concatenate([j.local_rotations for j in parts]),
                np.concatenate([j.global_rotations for j in parts]),
                np.concatenate([j.euler_deg for j in parts]),
                np.concatenate([j.valid for j in parts]),
            )
        return cls(
            seq=np.concatenate([b.seq for b in blocks]),
            t_host_ns=np.concatenate([b.t_host_ns for b in blocks]),
            positions=np.concatenate([b.positions for b in blocks]),
            rotations=np.concatenate([b.rotations for b in blocks]),
            valid=np.concatenate([b.valid for b in blocks]),
            filled=np.concatenate([b.filled for b in blocks]),
            residual=np.concatenate([b.residual for b in blocks]),
            t_device_ns=joined_times("t_device_ns"),
            t_last_byte_ns=joined_times("t_last_byte_ns"),
            timecodes=joined_list("timecodes"),
            joints=joints,
            unlabelled=joined_list("unlabelled"),
        )

    @classmethod
    def empty(cls, channel_count: int) -> FrameBlock:
        return cls.of_size(0, channel_count)

    @classmethod
    def of_size(cls, frame_count: int, channel_count: int) -> FrameBlock:
        """``frame_count`` frames with every channel missing, identity rotations, seq 0.."""
        rotations = np.zeros((frame_count, channel_count, 4))
        rotations[:, :, 3] = 1.0
        return cls(
            seq=np.arange(frame_count, dtype=np.int64),
            t_host_ns=np.zeros(frame_count, dtype=np.int64),
            positions=np.zeros((frame_count, channel_count, 3)),
            rotations=rotations,
            valid=np.zeros((frame_count, channel_count), dtype=bool),
            filled=np.zeros((frame_count, channel_count), dtype=bool),
            residual=np.zeros((frame_count, channel_count)),
        )


@dataclass(frozen=True, slots=True)
class RawRecord:
    """Bytes one device sent, as read, with the host time they arrived."""

    device: str
    t_host_ns: int
    data: bytes


@dataclass
class TakeData:
    """A whole take in memory: what converters read and write."""

    header: TakeHeader
    frames: FrameBlock
    raw: list[RawRecord] = field(default_factory=list)

    @property
    def frame_count(self) -> int:
        return len(self.frames)

    def times_s(self) -> FloatArray:
        """Each frame's time in seconds from the first frame."""
        if len(self.frames) == 0:
            return np.zeros(0)
        return np.asarray((self.frames.t_host_ns - self.frames.t_host_ns[0]) / 1e9, dtype=np.float64)


def seq_gaps(previous_seq: int | None, seqs: IntArray) -> list[tuple[int, int]]:
    """Where ``seqs`` (after ``previous_seq``) skip numbers: (seq before the gap, frames missing)."""
    all_seqs = seqs if previous_seq is None else np.concatenate([[previous_seq], seqs])
    steps = np.diff(all_seqs)
    return [(int(all_seqs[i]), int(steps[i] - 1)) for i in np.nonzero(steps > 1)[0]]


def regular_times_ns(start_ns: int, frame_count: int, rate_hz: float) -> IntArray:
    """Host times of ``frame_count`` frames at ``rate_hz`` from ``start_ns``, rounded to whole ns."""
    return start_ns + np.round(np.arange(frame_count) * (1e9 / rate_hz)).astype(np.int64)

"""The angle-extraction stage and the SDF glue from a rig's channels to a skeleton pose; numerics elsewhere.

A ``JointModel`` is built once from an SDF source and a rig's channel names: how each joint's
position comes from markers (weighted means), sensors or a skeleton-shaped source (BVH joints),
and which joints have a measured segment frame (Plug-in Gait's points, sensors, BVH rotations).
``JointModel.angles`` runs the compiled loops of ``capd.processing.rotation_kernels`` (planned by
``capd.processing.rotations``) over (T, ...) arrays, so the live stage (T = 1, state carried
between frames) and the offline command (a whole take) share one code path; the paper's link
angles (``capd.processing.paper_angles``) are worked out when first read (the live stage reads
them every frame, for ``frame.links``).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from capd.errors import ConfigError, Problem, SkeletonError
from capd.frame import BoolArray, FloatArray, Frame, JointFrame, LinkFrame
from capd.processing.paper_angles import RunningLengths, link_angles, robust_lengths
from capd.processing.rotation_kernels import AngleMemory, AnglePlan, PosePlan, joint_pose, local_angles
from capd.processing.rotations import IndexArray, RotationSolver, euler_axes, kernel_input
from capd.quat import rotated
from capd.rig_context import RigContext
from capd.skeleton import Skeleton, Source
from capd.stages import StageSpec


@dataclass(frozen=True)
class AnglesOptions:
    """``[[stage]] kind = "angles"``: joint rotations, Euler angles and the paper's link angles of
    the rig's skeleton (``[rig] sdf``)."""

    source: str | None = None  # the SDF source the rig's channels follow; its first if unset
    min_projection_m: float = 0.01  # a link's projection shorter than this has no angle in that plane
    length_window: int = 240  # measured frames (from the rig's ring) over which link lengths are a median

    def check(self) -> list[Problem]:
        problems = []
        if self.min_projection_m < 0:
            problems.append(Problem("min_projection_m", "must not be negative"))
        if self.length_window < 1:
            problems.append(Problem("length_window", "must be at least 1"))
        return problems


@dataclass
class AngleState:
    """What the live stage carries from one frame to the next (signs and unwrapping); the
    kernels update the arrays in place."""

    quaternions: FloatArray | None = None  # (J, 4) the last local quaternions; None before the first frame
    euler: FloatArray | None = None  # (J, 3) the last valid raw Euler angles, NaN where none yet


@dataclass(frozen=True)
class JointAngles:
    """The angles of a pose over T frames (J joints, L links)."""

    positions: FloatArray  # (T, J, 3)
    positions_valid: BoolArray  # (T, J)
    global_rotations: FloatArray  # (T, J, 4)
    local_rotations: FloatArray  # (T, J, 4)
    euler_deg: FloatArray  # (T, J, 3) in each joint's SDF convention
    rotations_valid: BoolArray  # (T, J)
    link_vectors: FloatArray  # (T, L, 3), NaN where a link's joints are not seen
    entering: IndexArray  # (L,) the link entering each link's proximal joint, -1 if none
    min_projection_m: float

    @functools.cached_property
    def _paper_angles(self) -> tuple[FloatArray, FloatArray]:
        # Worked out when first read: the live stage's frames carry joint rotations, not these.
        return link_angles(self.link_vectors, self.entering, self.min_projection_m)

    @property
    def absolute_deg(self) -> FloatArray:
        """(T, L, 3) the paper's absolute angles in planes XY, YZ, ZX."""
        return self._paper_angles[0]

    @property
    def relative_deg(self) -> FloatArray:
        """(T, L, 3) the paper's relative angles from the link entering the proximal joint; NaN if none."""
        return self._paper_angles[1]


class JointModel:
    """How a source's channels give a skeleton's joint positions and segment frames."""

    def __init__(self, skeleton: Skeleton, source: Source, channel_names: Sequence[str]) -> None:
        self.skeleton = skeleton
        self.names = skeleton.joint_names
        self.parents = skeleton.parent_indices()
        joints = list(skeleton.joints.values())
        self.rest = np.array([j.offset for j in joints], dtype=np.float64).reshape(-1, 3)
        self.orders = [j.euler_order for j in joints]
        self.signs = np.array([j.euler_signs for j in joints], dtype=np.float64).reshape(-1, 3)
        self.columns = np.array([j.euler_columns for j in joints], dtype=np.intp).reshape(-1, 3)
        self.offsets = np.array([j.euler_offsets_deg for j in joints], dtype=np.float64).reshape(-1, 3)
        count, channels = len(joints), len(channel_names)
        index = {name: i for i, name in enumerate(self.names)}
        column = {source.label_key(name): i for i, name in enumerate(channel_names)}
        self.weights = np.zeros((count, channels))
        self.needs = np.zeros((count, channels), dtype=bool)
        self.frame_points = np.full((count, 4), -1, dtype=np.intp)
        self.rotation_channel = np.full(count, -1, dtype=np.intp)
        missing: list[str] = []
        if source.kind == "markers":
            for joint, estimate in source.joints.items():
                if all(m in column for m in estimate.markers):
                    for marker, weight in zip(estimate.markers, estimate.weights, strict=True):
                        self.weights[index[joint], column[marker]] += weight
                        self.needs[index[joint], column[marker]] = True
                else:
                    missing.extend(m for m in estimate.markers if m not in column)
            for joint, frame in source.frames.items():
                points = (frame.origin, frame.x, frame.y, frame.z)
                if all(p in column for p in points):
                    self.frame_points[index[joint]] = [column[p] for p in points]
                else:
                    missing.extend(p for p in points if p not in column)
        else:
            mapping = source.channels if source.kind == "sensors" else source.joint_names
            for channel, joint in mapping.items():
                found = column.get(source.label_key(channel))
                if found is None:
                    missing.append(channel)
                    continue
                self.weights[index[joint], found] = 1.0
                self.needs[index[joint], found] = True
                self.rotation_channel[index[joint]] = found
        offset_joints, offset_channels, offset_vectors = [], [], []
        for joint, offset in source.offsets.items():
            found = column.get(source.label_key(offset.channel))
            if found is not None:
                self.needs[index[joint], found] = True  # placed by ``pose`` from the sensor's pose
                offset_joints.append(index[joint])
                offset_channels.append(found)
                offset_vectors.append(offset.offset)
        self.offset_joints = np.array(offset_joints, dtype=np.intp)
        self.offset_channels = np.array(offset_channels, dtype=np.intp)
        self.offset_vectors = np.array(offset_vectors, dtype=np.float64).reshape(-1, 3)
        self.missing = sorted(set(missing))
        self.observable: BoolArray = np.any(self.needs, axis=1)
        members = [np.flatnonzero(row) for row in self.needs]
        self.pose_plan = PosePlan(
            member_start=np.cumsum([0] + [len(m) for m in members], dtype=np.intp),
            member_channel=np.concatenate([*members, np.zeros(0, dtype=np.intp)]).astype(np.intp),
            member_weight=np.concatenate([self.weights[j, m] for j, m in enumerate(members)] + [np.zeros(0)]),
            frame_points=self.frame_points,
            rotation_channel=self.rotation_channel,
        )
        self._no_rotations = np.zeros((0, channels, 4))
        self.has_frames = bool(np.any(self.frame_points[:, 0] >= 0))
        self.has_rotation_channels = bool(np.any(self.rotation_channel >= 0))
        if not self.observable.any():
            raise SkeletonError(
                skeleton.path,
                [
                    Problem(
                        f"sources.{source.name}",
                        f"none of its channels is in the input (missing: {', '.join(self.missing[:8])})",
                    )
                ],
            )
        self.reference = np.array([self._observable_ancestor(j) for j in range(count)], dtype=np.intp)
        self.solver = RotationSolver(self.parents, self.rest, self.observable)
        self.angle_plan = AnglePlan(
            reference=self.reference,
            axes=euler_axes(tuple(self.orders)),
            signs=self.signs,
            columns=self.columns,
            offsets=self.offsets,
        )
        link_names = list(source.measures) if source.measures else list(skeleton.links)
        self.link_names = link_names
        self.link_ends = np.array(
            [(index[skeleton.links[n].proximal], index[skeleton.links[n].distal]) for n in link_names], dtype=np.intp
        ).reshape(-1, 2)
        entering = {skeleton.links[n].distal: i for i, n in enumerate(link_names)}
        self.entering = np.array([entering.get(skeleton.links[n].proximal, -1) for n in link_names], dtype=np.intp)

    def _observable_ancestor(self, joint: int) -> int:
        parent = self.parents[joint]
        while parent >= 0 and not self.observable[parent]:
            parent = self.parents[parent]
        return parent

    def pose(
        self, positions: FloatArray, valid: BoolArray, rotations: FloatArray | None = None
    ) -> tuple[FloatArray, BoolArray, FloatArray, BoolArray]:
        """Joint positions (T, J, 3) with validity, and known segment rotations (T, J, 3, 3) with
        validity (no frames, (0, J, ...), when the source measures none)."""
        measured = rotations is not None and self.has_rotation_channels
        joints, joints_valid, known, known_valid = joint_pose(
            kernel_input(positions, np.float64),
            kernel_input(valid, np.bool_),
            kernel_input(rotations, np.float64) if rotations is not None and measured else self._no_rotations,
            self.pose_plan,
            self.has_frames or measured,
        )
        if len(self.offset_joints):
            if rotations is None:
                joints_valid[:, self.offset_joints] = False
            else:
                sensor = rotations[:, self.offset_channels]
                joints[:, self.offset_joints] = positions[:, self.offset_channels] + rotated(
                    sensor, self.offset_vectors
                )
        return joints, joints_valid, known, known_valid

    def angles(
        self,
        positions: FloatArray,
        valid: BoolArray,
        rotations: FloatArray | None = None,
        min_projection_m: float = 0.01,
        state: AngleState | None = None,
    ) -> JointAngles:
        """Every angle of T frames of channel data (``rotations`` for sensor or BVH sources)."""
        joint_positions, joint_valid, known, known_valid = self.pose(positions, valid, rotations)
        global_matrices, global_valid = self.solver.solve(joint_positions, joint_valid, known, known_valid)
        state = state if state is not None else AngleState()
        started = state.quaternions is not None
        if state.quaternions is None:
            state.quaternions = np.zeros((len(self.names), 4))
        if state.euler is None:
            state.euler = np.full((len(self.names), 3), np.nan)
        global_q, local_q, local_valid, euler = local_angles(
            global_matrices, global_valid, self.angle_plan, AngleMemory(state.quaternions, state.euler), started
        )
        vectors = joint_positions[:, self.link_ends[:, 1]] - joint_positions[:, self.link_ends[:, 0]]
        link_valid = joint_valid[:, self.link_ends[:, 1]] & joint_valid[:, self.link_ends[:, 0]]
        vectors[~link_valid] = np.nan
        return JointAngles(
            positions=joint_positions,
            positions_valid=joint_valid,
            global_rotations=global_q,
            local_rotations=local_q,
            euler_deg=euler,
            rotations_valid=local_valid,
            link_vectors=vectors,
            entering=self.entering,
            min_projection_m=min_projection_m,
        )

    def link_lengths(self, angles: JointAngles) -> FloatArray:
        """Robust (median) length of each link over the frames given."""
        return robust_lengths(np.nan_to_num(angles.link_vectors), np.all(np.isfinite(angles.link_vectors), axis=-1))


def source_for(skeleton: Skeleton, name: str | None) -> Source:
    """The SDF source ``name`` (its first source if None); SkeletonError when there is none."""
    try:
        return skeleton.source(name)
    except KeyError:
        raise SkeletonError(skeleton.path, [Problem("sources", f"no source {name!r} to map the input with")]) from None


class AnglesStage:
    """Live angle extraction: fills ``frame.joints`` and ``frame.links`` (the paper's link angles,
    each link's length now, its first-frame length and its robust running length over measured,
    not filled, frames: ``RunningLengths``, one median a frame, where ``link_lengths`` would read
    and solve the ring's whole window every frame)."""

    name = "angles"

    def __init__(self, options: AnglesOptions, context: RigContext) -> None:
        if context.skeleton is None:
            raise ConfigError("[rig]", [Problem("sdf", "an angles stage needs the rig's skeleton")])
        self.options = options
        self.model = JointModel(context.skeleton, source_for(context.skeleton, options.source), context.layout.names)
        self.ring = context.ring
        self.state = AngleState()
        self.lengths = RunningLengths(len(self.model.link_names), options.length_window)
        warm_up = Frame.empty(len(context.layout))  # compiles the kernels now, not on the first live frame
        self.model.angles(warm_up.positions[None], warm_up.valid[None], warm_up.rotations[None], state=AngleState())
        link_angles(np.zeros((1, len(self.model.link_names), 3)), self.model.entering, options.min_projection_m)

    @property
    def link_lengths(self) -> FloatArray:
        """Per link, the median length over the last ``length_window`` measured frames (NaN if unseen)."""
        window = self.ring.window(self.options.length_window)
        joints, seen, _, _ = self.model.pose(window.positions, window.valid)
        ends = self.model.link_ends
        vectors = joints[:, ends[:, 1]] - joints[:, ends[:, 0]]
        lengths = np.sqrt(np.einsum("tij,tij->ti", vectors, vectors))
        both = seen[:, ends[:, 1]] & seen[:, ends[:, 0]]
        result: FloatArray = np.full(len(ends), np.nan)
        for link in np.flatnonzero(both.any(axis=0)):
            result[link] = float(np.median(lengths[both[:, link], link]))
        return result

    def process(self, frame: Frame) -> Frame:
        angles = self.model.angles(
            frame.positions[None],
            frame.valid[None],
            frame.rotations[None],
            self.options.min_projection_m,
            self.state,
        )
        frame.joints = JointFrame(
            names=self.model.names,
            positions=angles.positions[0],
            local_rotations=angles.local_rotations[0],
            global_rotations=angles.global_rotations[0],
            euler_deg=angles.euler_deg[0],
            euler_orders=self.model.orders,
            valid=angles.rotations_valid[0] & angles.positions_valid[0],
        )
        vectors = angles.link_vectors[0]
        lengths = np.sqrt(np.einsum("ij,ij->i", vectors, vectors))
        unmeasured = frame.filled | ~frame.valid
        joint_measured = ~np.any(self.model.needs & unmeasured, axis=1)
        ends = self.model.link_ends
        self.lengths.update(np.where(joint_measured[ends[:, 0]] & joint_measured[ends[:, 1]], lengths, np.nan))
        frame.links = LinkFrame(
            names=self.model.link_names,
            absolute_deg=angles.absolute_deg[0],
            relative_deg=angles.relative_deg[0],
            length_m=lengths,
            first_length_m=self.lengths.first.copy(),
            robust_length_m=self.lengths.robust.copy(),
        )
        return frame


def history_frames(options: AnglesOptions, rate_hz: float) -> int:
    """The measured frames the link lengths are read over."""
    return options.length_window


SPEC = StageSpec(
    kind="angles", options=AnglesOptions, build=AnglesStage, needs_skeleton=True, history_frames=history_frames
)

"""A skeleton's motion in capd's conventions and its take; the step between BVH/ASF files and takes.

No file format here: the BVH and ASF/AMC readers build a ``JointMotion``; ``motion_to_take``
runs forward kinematics and lays the joints out as a take's channels and joint frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from capd.frame import Channel, ChannelKind, FloatArray, RigLayout
from capd.takes.joints import Skeleton
from capd.takes.model import FrameBlock, JointBlock, TakeData, TakeHeader, regular_times_ns


@dataclass(frozen=True)
class JointMotion:
    """A skeleton's motion in capd's conventions, the middle step between files and takes.

    ``local_rotations`` (T, J, 4); ``translations`` (T, J, 3) metres, each joint in its parent's
    frame; ``euler_deg`` (T, J, 3) about capd's axes in ``euler_orders``.
    """

    skeleton: Skeleton
    rate_hz: float
    local_rotations: FloatArray
    translations: FloatArray
    euler_deg: FloatArray
    euler_orders: list[str]


def motion_to_take(motion: JointMotion, rig: str, source: dict[str, Any], start_ns: int = 0) -> TakeData:
    """A take whose channels are the skeleton's joints (global positions and rotations)."""
    skeleton = motion.skeleton
    positions, global_rotations = skeleton.forward(motion.local_rotations, motion.translations)
    frame_count, joint_count = positions.shape[:2]
    layout = RigLayout(
        rig,
        [Channel(name, ChannelKind.JOINT, source.get("format", "file"), i) for i, name in enumerate(skeleton.names)],
    )
    block = FrameBlock.of_size(frame_count, joint_count)
    block.t_host_ns = regular_times_ns(start_ns, frame_count, motion.rate_hz)
    block.positions = positions
    block.rotations = global_rotations
    block.valid[:] = True
    block.joints = JointBlock(
        names=skeleton.names,
        euler_orders=list(motion.euler_orders),
        positions=positions,
        local_rotations=motion.local_rotations,
        global_rotations=global_rotations,
        euler_deg=motion.euler_deg,
        valid=np.ones((frame_count, joint_count), dtype=bool),
    )
    header = TakeHeader(
        layout=layout,
        rate_hz=motion.rate_hz,
        host_start_ns=start_ns,
        wall_start_ns=0,
        skeleton=skeleton,
        source=source,
    )
    return TakeData(header, block)

"""Plug-in Gait check: capd's joint rotations from PiG's segment frames reproduce Vicon's joint angles."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from capd.formats.c3d import read_c3d
from capd.skeleton import load_sdf
from capd.stages.angles import JointModel

TAKE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d" / "PiG_Motion-FlatFoot-Full.c3d"


@pytest.mark.skipif(not TAKE.is_file(), reason=f"Plug-in Gait take not found at {TAKE}")
@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("joint", ["hip", "knee", "ankle"])
def test_joint_angles_match_plug_in_gait_within_a_tenth_of_a_degree(side: str, joint: str) -> None:
    take = read_c3d(TAKE)
    skeleton = load_sdf("plug-in-gait")
    model = JointModel(skeleton, skeleton.source("c3d"), take.labels)
    angles = model.angles(take.positions, take.valid)
    label = f"{side[0].upper()}{joint.capitalize()}Angles"
    column = take.index(label)
    vicon = take.positions[:, column] / take.metres_per_unit  # angle outputs are stored as points, in degrees
    index = model.names.index(f"{side}_{joint}")
    both = take.valid[:, column] & angles.rotations_valid[:, index]
    assert both.sum() > 0.9 * take.frame_count
    rms = np.sqrt(np.mean((angles.euler_deg[both, index] - vicon[both]) ** 2, axis=0))
    assert np.all(rms < 0.1), f"{label}: RMS per axis {rms} degrees"
    assert np.ptp(vicon[both, 0]) > 10.0  # the take really moves this joint

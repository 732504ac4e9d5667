"""The paper's link angles on hand-made planar linkages, and the angles stage on a live frame."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capd.formats.c3d import read_c3d
from capd.frame import Channel, ChannelKind, Frame, RigLayout
from capd.processing.paper_angles import absolute_angles, relative_angles, robust_lengths
from capd.processing.rotation_kernels import quaternion_of
from capd.processing.rotations import continuous_signs, euler_from_matrices
from capd.rig_context import offline_context
from capd.skeleton import load_sdf
from capd.stages.angles import SPEC as ANGLES
from capd.stages.angles import AnglesOptions, AngleState, JointModel


def _planar(*angles_deg: float, lengths: tuple[float, ...] | None = None) -> np.ndarray:
    """Joint positions of a chain in the XY plane whose links point at ``angles_deg``."""
    lengths = lengths or tuple(1.0 for _ in angles_deg)
    points = [np.zeros(3)]
    for angle, length in zip(angles_deg, lengths, strict=True):
        step = length * np.array([math.cos(math.radians(angle)), math.sin(math.radians(angle)), 0.0])
        points.append(points[-1] + step)
    return np.array(points)


def test_absolute_angles_of_a_planar_link_in_each_plane() -> None:
    link = _planar(30.0)[1] - _planar(30.0)[0]
    xy, yz, zx = absolute_angles(link, min_projection=1e-3)
    assert xy == pytest.approx(30.0)
    assert yz == pytest.approx(0.0)  # along +Y in the YZ plane: its first axis
    assert zx == pytest.approx(90.0)  # X is the ZX plane's second axis


def test_absolute_angle_in_the_lower_half_plane_is_above_180() -> None:
    (xy, _, _) = absolute_angles(np.array([1.0, -1.0, 0.0]), 1e-3)
    assert xy == pytest.approx(315.0)


def test_relative_angle_left_turn_is_alpha_and_right_turn_is_360_minus_alpha() -> None:
    # The links turn 60° at the joint, so the vectors from the joint to its neighbours are 120° apart.
    left = _planar(0.0, 60.0)
    right = _planar(0.0, -60.0)
    for chain, expected in ((left, 120.0), (right, 240.0)):
        entering, leaving = chain[1] - chain[0], chain[2] - chain[1]
        xy = relative_angles(entering, leaving, 1e-3)[0]
        assert xy == pytest.approx(expected)


def test_a_straight_limb_reads_180_and_a_folded_one_0() -> None:
    straight = _planar(45.0, 45.0)
    folded = _planar(45.0, 225.0)
    assert relative_angles(straight[1] - straight[0], straight[2] - straight[1], 1e-3)[0] == pytest.approx(180.0)
    assert relative_angles(folded[1] - folded[0], folded[2] - folded[1], 1e-3)[0] == pytest.approx(0.0)


def test_nearly_straight_limbs_do_not_wrap() -> None:
    # Bent 0.5° either way: 179.5° and 180.5°, never a jump across 0°/360° (the turning angle's wrap).
    for bend, expected in ((0.5, 179.5), (-0.5, 180.5)):
        chain = _planar(30.0, 30.0 + bend)
        value = relative_angles(chain[1] - chain[0], chain[2] - chain[1], 1e-3)[0]
        assert value == pytest.approx(expected, abs=1e-9)


def test_three_link_chain_relative_angles_sum_to_the_absolute_turn() -> None:
    chain = _planar(10.0, 100.0, 40.0, lengths=(0.4, 0.3, 0.2))
    links = np.diff(chain, axis=0)
    relative = relative_angles(links[:-1], links[1:], 1e-3)[:, 0]
    assert relative == pytest.approx([90.0, 240.0])  # a left turn of 90°, then a right turn of 60°
    assert absolute_angles(links, 1e-3)[:, 0] == pytest.approx([10.0, 100.0, 40.0])


def test_a_link_seen_end_on_has_no_angle_in_that_plane() -> None:
    vertical = np.array([0.0, 0.0, 0.5])
    xy, yz, zx = absolute_angles(vertical, min_projection=0.01)
    assert math.isnan(xy)
    assert yz == pytest.approx(90.0)
    assert zx == pytest.approx(0.0)
    almost = np.array([0.004, 0.003, 0.5])  # projected length 5 mm < 10 mm
    assert math.isnan(absolute_angles(almost, 0.01)[0])
    assert math.isnan(relative_angles(np.array([1.0, 0.0, 0.0]), almost, 0.01)[0])


def test_robust_lengths_ignore_a_bad_frame_and_gaps() -> None:
    links = np.tile(np.array([[0.3, 0.4, 0.0]]), (9, 1, 1))
    links[4] *= 3.0  # one mislabelled frame
    valid = np.ones((9, 1), dtype=bool)
    valid[2] = False
    assert robust_lengths(links, valid)[0] == pytest.approx(0.5)


def test_euler_angles_unwrap_across_180_degrees() -> None:
    angles = np.radians(np.arange(150.0, 220.0, 10.0))
    matrices = np.zeros((len(angles), 1, 3, 3))
    for t, a in enumerate(angles):
        c, s = math.cos(a), math.sin(a)
        matrices[t, 0] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    euler = euler_from_matrices(matrices, np.ones((len(angles), 1), dtype=bool), ["ZXY"])
    assert euler[:, 0, 0] == pytest.approx(np.arange(150.0, 220.0, 10.0))
    later = euler_from_matrices(matrices[-1:], np.ones((1, 1), dtype=bool), ["ZXY"], previous=euler[-2, :, :])
    assert later[0, 0, 0] == pytest.approx(210.0)


def test_euler_angles_match_scipy_in_every_order_and_at_gimbal_lock() -> None:
    orders = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]
    rng = np.random.default_rng(4)
    for order in orders:
        free = rng.uniform(-170.0, 170.0, (50, 3)) * [1.0, 0.5, 1.0]
        locked = np.column_stack([rng.uniform(-170.0, 170.0, 20), np.repeat([90.0, -90.0], 10), np.zeros(20)])
        expected = np.concatenate([free, locked])
        matrices = Rotation.from_euler(order, expected, degrees=True).as_matrix()[:, None]
        valid = np.zeros((len(matrices), 1), dtype=bool)
        for t in range(len(matrices)):  # frame by frame: no unwrapping between unrelated rotations
            valid[:] = False
            valid[t] = True
            got = euler_from_matrices(matrices, valid, [order])[t, 0]
            assert got == pytest.approx(expected[t], abs=1e-6), order


def test_quaternions_of_matrices_match_scipy_signs_included() -> None:
    rotations = Rotation.random(200, rng=np.random.default_rng(2))
    matrices = np.concatenate([rotations.as_matrix(), np.diag([1.0, -1.0, -1.0])[None], np.eye(3)[None]])
    out = np.empty(4)
    for matrix in matrices:
        quaternion_of(matrix, out)
        assert np.allclose(out, Rotation.from_matrix(matrix).as_quat(), atol=1e-12)


def test_quaternion_signs_stay_on_one_hemisphere() -> None:
    q = np.array([[[0.0, 0.0, 0.1, 0.995]], [[0.0, 0.0, -0.2, -0.98]], [[0.0, 0.0, 0.3, 0.954]]])
    fixed = continuous_signs(q)
    assert np.all(np.sum(fixed[1:] * fixed[:-1], axis=-1) > 0)


@pytest.mark.slow
def test_angles_stage_fills_joint_frame_from_sensors() -> None:
    names = [f"fastrak-{i}" for i in range(1, 5)]
    layout = RigLayout("rig", [Channel(n, ChannelKind.SENSOR, "fastrak", i + 1) for i, n in enumerate(names)])
    context = offline_context(layout, 120.0, load_sdf("fastrak-4"), ring_frames=4)
    stage = ANGLES.build(AnglesOptions(), context)
    frame = Frame.empty(4)
    frame.valid[:] = True
    frame.positions[:] = [[0.0, 0.0, 1.0], [0.0, 0.0, 1.6], [0.0, 0.6, 1.3], [0.0, -0.6, 1.3]]
    half = math.sqrt(0.5)
    frame.rotations[1] = [0.0, 0.0, half, half]  # head turned 90° left
    context.ring.push(frame)
    out = stage.process(frame)
    joints = out.joints
    assert joints is not None
    head = list(joints.names).index("head")
    pelvis = list(joints.names).index("pelvis")
    assert joints.valid[head] and joints.valid[pelvis]
    assert joints.euler_deg[head][0] == pytest.approx(90.0)  # ZXY: first angle about Z
    assert np.allclose(joints.positions[head], [0.0, 0.0, 1.6])


TAKE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d" / "cmu_85_02.c3d"


@pytest.mark.skipif(not TAKE.is_file(), reason=f"CMU take not found at {TAKE}")
def test_joint_angles_do_not_depend_on_where_the_actor_stands() -> None:
    take = read_c3d(TAKE)
    skeleton = load_sdf("cmu-41")
    model = JointModel(skeleton, skeleton.source("c3d"), take.labels)
    positions = take.positions[:60]
    moved = Rotation.from_euler("z", 70, degrees=True).apply(positions.reshape(-1, 3)).reshape(positions.shape)
    moved += [5.0, -3.0, 0.2]
    here = model.angles(positions, take.valid[:60])
    there = model.angles(moved, take.valid[:60])
    assert np.array_equal(here.rotations_valid, there.rotations_valid)
    not_root = [i for i, p in enumerate(model.parents) if p >= 0]
    valid = here.rotations_valid[:, not_root]
    assert valid.sum() > 0.8 * valid.size
    a = here.local_rotations[:, not_root][valid]
    b = there.local_rotations[:, not_root][valid]
    assert np.allclose(np.abs(np.sum(a * b, axis=-1)), 1.0, atol=1e-9)


PIG = TAKE.with_name("PiG_Motion-FlatFoot-Full.c3d")


@pytest.mark.skipif(not PIG.is_file(), reason=f"takes not found beside {TAKE}")
@pytest.mark.parametrize(("path", "sdf"), [(TAKE, "cmu-41"), (PIG, "plug-in-gait")])
def test_a_live_frame_gets_the_rotations_of_the_whole_take_path(path: Path, sdf: str) -> None:
    take = read_c3d(path)
    skeleton = load_sdf(sdf)
    model = JointModel(skeleton, skeleton.source("c3d"), take.labels)
    whole = model.angles(take.positions[:25], take.valid[:25])
    for t in range(25):
        one = model.angles(take.positions[t : t + 1], take.valid[t : t + 1])
        assert np.array_equal(one.rotations_valid[0], whole.rotations_valid[t])
        same = np.abs(np.sum(one.global_rotations[0] * whole.global_rotations[t], axis=-1))
        assert np.allclose(same, 1.0, atol=1e-12)


@pytest.mark.skipif(not TAKE.is_file(), reason=f"CMU take not found at {TAKE}")
def test_a_live_series_carries_signs_and_unwrapping_as_the_whole_take_does() -> None:
    take = read_c3d(TAKE)
    skeleton = load_sdf("cmu-41")
    model = JointModel(skeleton, skeleton.source("c3d"), take.labels)
    valid = take.valid[:80].copy()
    valid[20:30, :3] = False  # joints drop out and come back mid-series
    whole = model.angles(take.positions[:80], valid)
    state = AngleState()
    for t in range(80):
        one = model.angles(take.positions[t : t + 1], valid[t : t + 1], state=state)
        np.testing.assert_array_equal(one.local_rotations[0], whole.local_rotations[t])
        np.testing.assert_array_equal(one.euler_deg[0], whole.euler_deg[t])

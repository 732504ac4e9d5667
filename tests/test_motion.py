"""The motion library's laws on real motions (the shared BVH, ASF/AMC and C3D files)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from capd.errors import FormatError, UsageError
from capd.formats.convert import load
from capd.frame import FloatArray
from capd.motion import blending, filtering, joining, timing
from capd.motion.clip import Motion, from_take
from capd.motion.interpolate import sample
from capd.motion.markers import add_markers, format_sidecar, matched_times, parse_sidecar
from capd.takes.model import TimeMarker

WALK = "bvh/bandai_walk_normal_002.bvh"
RUN = "bvh/bandai_run_normal_001.bvh"
SINE = "bvh/fairmotion_sinusoidal.bvh"
AMC = "bvh/cmu_11_01.amc"
C3D = "c3d/cmu_85_02.c3d"


def motion(shared: Path, name: str) -> Motion:
    path = str(shared / name)
    return from_take(load(path), path)


def angles_deg(a: FloatArray, b: FloatArray) -> FloatArray:
    """The angle between rotations (…, 4), degrees, whatever their signs."""
    dot = np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0)
    angle: FloatArray = np.degrees(2.0 * np.arccos(dot))
    return angle


def assert_same_motion(result: Motion, expected: Motion, tolerance: float = 1e-9) -> None:
    assert result.frame_count == expected.frame_count
    assert result.names == expected.names
    same_sign = np.abs(result.rotations - expected.rotations).max(axis=-1)
    other_sign = np.abs(result.rotations + expected.rotations).max(axis=-1)
    assert np.minimum(same_sign, other_sign).max() <= max(tolerance, 1e-12)
    np.testing.assert_allclose(result.positions, expected.positions, atol=tolerance, rtol=0)


def global_positions(m: Motion) -> FloatArray:
    assert m.skeleton is not None
    positions, _ = m.skeleton.forward(m.rotations, m.positions)
    return positions


def joint_speeds(m: Motion) -> FloatArray:
    """(T-1, J) speed of every joint between frames, m/s."""
    speeds: FloatArray = np.linalg.norm(np.diff(global_positions(m), axis=0), axis=2) * m.rate_hz
    return speeds


def ground_frame_positions(m: Motion) -> FloatArray:
    """Global joint positions seen from the body's ground frame (its horizontal place and facing removed)."""
    joint = joining.body_joint(m)
    assert joint is not None
    body_position, body_rotation = joining.body_pose(m, joint)
    axis = joining.facing_axis(body_rotation[0])
    facing = joining.heading(body_rotation, axis)
    relative = (
        global_positions(m) - np.concatenate([body_position[:, :2], np.zeros((m.frame_count, 1))], axis=1)[:, None]
    )
    c, s = np.cos(-facing)[:, None], np.sin(-facing)[:, None]
    turned = relative.copy()
    turned[..., 0] = c * relative[..., 0] - s * relative[..., 1]
    turned[..., 1] = s * relative[..., 0] + c * relative[..., 1]
    return turned


def as_long_as(m: Motion, other: Motion) -> Motion:
    """``m`` time-warped to ``other``'s length (so two motions blend frame for frame)."""
    return timing.warp(m, [(m.duration_s, other.duration_s)])


# ------------------------------------------------------------------------------ blend


def test_blend_with_weights_one_zero_returns_the_first_operand(shared_data: Path) -> None:
    walk = motion(shared_data, WALK)
    run = as_long_as(motion(shared_data, RUN), walk)
    result = blending.blend([walk, run], [1.0, 0.0])
    assert_same_motion(result, walk, tolerance=1e-12)


def test_a_motion_blended_with_itself_is_itself(shared_data: Path) -> None:
    for name in (WALK, AMC, SINE):
        original = motion(shared_data, name)
        assert_same_motion(blending.blend([original, original], [0.3, 0.7]), original, tolerance=1e-12)
        assert_same_motion(blending.blend([original, original, original]), original, tolerance=1e-12)


def test_an_even_blend_of_two_motions_lies_between_them(shared_data: Path) -> None:
    walk = motion(shared_data, WALK)
    run = as_long_as(motion(shared_data, RUN), walk)
    result = blending.blend([walk, run])
    to_walk = angles_deg(result.rotations, walk.rotations)
    to_run = angles_deg(result.rotations, blending.blend([run, run]).rotations)
    both = angles_deg(walk.rotations, run.rotations)
    moving = both > 1.0
    np.testing.assert_allclose(to_walk[moving], both[moving] / 2, rtol=0.2, atol=0.5)
    np.testing.assert_allclose(to_run[moving], both[moving] / 2, rtol=0.2, atol=0.5)


def test_partial_blend_gives_legs_the_first_operand_and_arms_the_second(shared_data: Path) -> None:
    walk = motion(shared_data, WALK)
    run = as_long_as(motion(shared_data, RUN), walk)
    result = blending.blend([walk, run], parts=[(0, "Hips"), (1, "Spine")])
    legs = [walk.names.index(n) for n in ("UpperLeg_L", "LowerLeg_L", "Foot_L", "UpperLeg_R", "LowerLeg_R", "Toes_R")]
    arms = [walk.names.index(n) for n in ("Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_R", "Chest", "Head")]
    np.testing.assert_array_equal(result.rotations[:, legs], walk.rotations[:, legs])
    np.testing.assert_array_equal(result.rotations[:, arms], run.rotations[:, arms])
    hips = walk.names.index("Hips")
    np.testing.assert_array_equal(result.positions[:, hips], walk.positions[:, hips])  # the root's owner's path


def test_a_part_joint_the_skeleton_lacks_is_refused(shared_data: Path) -> None:
    walk = motion(shared_data, WALK)
    with pytest.raises(FormatError, match="has no joint 'Pelvis'"):
        blending.blend([walk, walk], parts=[(1, "Pelvis")])


def test_blend_refuses_operands_whose_hierarchies_differ_naming_the_joints(shared_data: Path) -> None:
    walk, sine = motion(shared_data, WALK), motion(shared_data, SINE)
    with pytest.raises(
        FormatError, match=r"fairmotion_sinusoidal.bvh: its hierarchy differs .* lacks joint_Root, Hips"
    ):
        blending.blend([walk, sine])
    moved = walk.skeleton
    assert moved is not None
    joints = list(moved.joints)
    hand = walk.names.index("Hand_R")
    joints[hand] = dataclasses.replace(joints[hand], parent=walk.names.index("UpperArm_L"))
    other = walk.replace(name="other.bvh", skeleton=dataclasses.replace(moved, joints=tuple(joints)))
    with pytest.raises(FormatError, match=r"other.bvh: .*Hand_R \(under UpperArm_L, not LowerArm_R\)"):
        blending.blend([walk, other])


def test_sync_makes_the_named_markers_coincide_within_a_frame(shared_data: Path) -> None:
    walk = add_markers(
        timing.resample(motion(shared_data, WALK), 120.0),
        [TimeMarker("LeftStrike", 0.2), TimeMarker("RightStrike", 0.55), TimeMarker("LeftStrike", 0.85)],
    )
    run = add_markers(
        timing.resample(motion(shared_data, RUN), 120.0),
        [TimeMarker("LeftStrike", 0.1), TimeMarker("RightStrike", 0.3), TimeMarker("LeftStrike", 0.7)],
    )
    result = blending.blend([walk, run], [0.0, 1.0], sync=True)
    assert result.frame_count == walk.frame_count
    assert [m.time_s for m in result.markers] == [0.2, 0.55, 0.85]
    for reference_s, run_s in matched_times(walk, run):
        pose = sample(run, np.array([run_s])).rotations[0]
        distance = angles_deg(result.rotations, pose[None]).max(axis=1)
        assert abs(int(np.argmin(distance)) - reference_s * walk.rate_hz) <= 1.0


def test_sync_refuses_markers_that_cannot_be_matched(shared_data: Path) -> None:
    walk = add_markers(motion(shared_data, WALK), [TimeMarker("A", 0.2), TimeMarker("B", 0.5)])
    run = motion(shared_data, RUN)
    with pytest.raises(FormatError, match="no marker name in common"):
        blending.blend([walk, run], sync=True)
    with pytest.raises(FormatError, match=r"1 markers 'A', .* has 2: they cannot be matched"):
        blending.blend([add_markers(walk, [TimeMarker("A", 0.9)]), add_markers(run, [TimeMarker("A", 0.1)])], sync=True)
    crossed = add_markers(run, [TimeMarker("A", 0.6), TimeMarker("B", 0.3)])
    with pytest.raises(FormatError, match="another order"):
        blending.blend([walk, crossed], sync=True)


# ------------------------------------------------------------------------------ filter


@pytest.mark.parametrize("name", [WALK, AMC, SINE])
def test_filter_with_all_gains_one_returns_the_input(shared_data: Path, name: str) -> None:
    original = motion(shared_data, name)
    for bands in range(1, 6):
        assert_same_motion(filtering.bands(original, [1.0] * bands), original, tolerance=1e-12)


def test_band_gains_change_only_what_they_select(shared_data: Path) -> None:
    walk = motion(shared_data, AMC)
    damped = filtering.bands(walk, [0.0, 0.0, 0.0, 1.0], joints=["lfemur"])
    knee = walk.names.index("lfemur")
    others = [i for i in range(len(walk.names)) if i != knee]
    np.testing.assert_array_equal(damped.rotations[:, others], walk.rotations[:, others])
    jerk_before = np.abs(np.diff(walk.rotations[:, knee], n=2, axis=0)).sum()
    jerk_after = np.abs(np.diff(damped.rotations[:, knee], n=2, axis=0)).sum()
    assert jerk_after < 0.5 * jerk_before


def test_lowpass_smooths_and_keeps_the_slow_motion(shared_data: Path) -> None:
    amc = motion(shared_data, AMC)
    smooth = filtering.lowpass(amc, 4.0)
    assert np.abs(np.diff(smooth.rotations, n=2, axis=0)).sum() < np.abs(np.diff(amc.rotations, n=2, axis=0)).sum()
    assert np.median(angles_deg(smooth.rotations, amc.rotations)) < 1.0
    with pytest.raises(FormatError, match="half its rate"):
        filtering.lowpass(amc, 60.0)
    with pytest.raises(FormatError, match="has no joint or channel Tail"):
        filtering.lowpass(amc, 4.0, ["Tail"])


# ------------------------------------------------------------------------------ cut, resample, warp


def test_cut_returns_exactly_the_frames_asked_for(shared_data: Path) -> None:
    walk = add_markers(motion(shared_data, WALK), [TimeMarker("a", 0.1), TimeMarker("b", 0.4), TimeMarker("c", 0.8)])
    piece = timing.cut(walk, "5f", "20f")
    assert piece.frame_count == 15
    np.testing.assert_array_equal(piece.rotations, walk.rotations[5:20])
    np.testing.assert_array_equal(piece.positions, walk.positions[5:20])
    assert piece.euler_deg is not None and walk.euler_deg is not None
    np.testing.assert_array_equal(piece.euler_deg, walk.euler_deg[5:20])
    assert [(m.name, round(m.time_s, 9)) for m in piece.markers] == [("b", round(0.4 - 5 / walk.rate_hz, 9))]
    by_seconds = timing.cut(walk, 0.2, 0.5)
    np.testing.assert_array_equal(by_seconds.rotations, walk.rotations[6:15])
    pieces = [timing.cut(walk, 0, "10f"), timing.cut(walk, "10f", "25f"), timing.cut(walk, "25f")]
    whole = pieces[0]
    for piece in pieces[1:]:
        whole = _append(whole, piece)
    np.testing.assert_array_equal(whole.rotations, walk.rotations)


def _append(first: Motion, second: Motion) -> Motion:
    return first.replace(
        rotations=np.concatenate([first.rotations, second.rotations]),
        positions=np.concatenate([first.positions, second.positions]),
    )


def test_cut_refuses_times_outside_the_motion(shared_data: Path) -> None:
    walk = motion(shared_data, WALK)
    with pytest.raises(FormatError, match=r"--from 5 s is outside the motion \(0 to 1 s\)"):
        timing.cut(walk, 5.0)
    with pytest.raises(FormatError, match="--to 2 s is after the motion's end"):
        timing.cut(walk, 0.0, 2.0)
    with pytest.raises(FormatError, match="holds no frame"):
        timing.cut(walk, 0.5, 0.5)
    with pytest.raises(UsageError, match="expected seconds"):
        timing.cut(walk, "ten")


def test_resample_keeps_the_frames_it_lands_on_and_the_span(shared_data: Path) -> None:
    walk = motion(shared_data, WALK)
    fine = timing.resample(walk, 120.0)
    assert fine.frame_count == 121
    assert fine.duration_s == pytest.approx(walk.duration_s, abs=1e-4)
    np.testing.assert_array_equal(fine.rotations[::4], walk.rotations)
    back = timing.resample(fine, 30.0)
    assert_same_motion(back, walk, tolerance=1e-9)


def test_warp_with_identity_keys_returns_the_input(shared_data: Path) -> None:
    for name in (WALK, AMC):
        original = motion(shared_data, name)
        assert_same_motion(timing.warp(original, [(0.25, 0.25), (0.5, 0.5)]), original, tolerance=0.0)
        assert_same_motion(timing.warp(original, []), original, tolerance=0.0)


def test_warp_puts_the_pose_at_each_key_where_it_says_and_moves_markers(shared_data: Path) -> None:
    walk = add_markers(motion(shared_data, WALK), [TimeMarker("contact", 0.5), TimeMarker("late", 0.9)])
    warped = timing.warp(walk, [(0.5, 0.8)])
    assert warped.frame_count == 40  # [0, 0.5] stretched to [0, 0.8], then the last 0.5 s as it was
    np.testing.assert_allclose(warped.rotations[24], walk.rotations[15], atol=1e-12)
    np.testing.assert_allclose(warped.rotations[-1], walk.rotations[-1], atol=1e-12)
    assert [round(m.time_s, 9) for m in warped.markers] == [0.8, 1.2]
    with pytest.raises(UsageError, match="keep time's order"):
        timing.warp(walk, [(0.2, 0.6), (0.4, 0.5)])
    with pytest.raises(FormatError, match="outside the motion"):
        timing.warp(walk, [(3.0, 1.0)])


def test_warp_displacement_keys_blend_in_and_out_smoothly(shared_data: Path) -> None:
    walk = timing.resample(motion(shared_data, WALK), 120.0)
    knee = walk.names.index("LowerLeg_L")
    keyed = timing.warp(walk, [], [timing.Displacement("LowerLeg_L", 0.5, rotate_deg=(0.0, 0.0, 20.0))])
    change = angles_deg(keyed.rotations[:, knee], walk.rotations[:, knee])
    assert change[60] == pytest.approx(20.0, abs=1e-6)
    assert change[0] < 1e-6
    assert change[-1] < 1e-6
    assert np.max(np.abs(np.diff(change))) < 1.0  # eased: no jump between frames
    others = [i for i in range(len(walk.names)) if i != knee]
    np.testing.assert_array_equal(keyed.rotations[:, others], walk.rotations[:, others])


# ------------------------------------------------------------------------------ concat, transition, cyclify


@pytest.mark.parametrize(("first", "second"), [(WALK, WALK), (WALK, RUN), (RUN, WALK)])
def test_concat_with_a_transition_has_no_pop_and_keeps_the_first_heading(
    shared_data: Path, first: str, second: str
) -> None:
    a = timing.resample(motion(shared_data, first), 120.0)
    b = timing.resample(motion(shared_data, second), 120.0)
    window = 0.3
    joined = joining.concatenate(a, b, window)
    frames = round(window * 120)
    assert joined.frame_count == a.frame_count + b.frame_count - frames
    start = a.frame_count - frames
    seam = joint_speeds(joined)[start - 1 : start + frames + 1].max(axis=0)
    inside = np.maximum(joint_speeds(a).max(axis=0), joint_speeds(b).max(axis=0))
    assert np.all(seam <= 1.5 * inside + 1e-9), dict(
        zip(a.names, (seam / np.maximum(inside, 1e-12)).round(2), strict=True)
    )
    joint = joining.body_joint(a)
    assert joint is not None
    path, _ = joining.body_pose(joined, joint)
    first_path, _ = joining.body_pose(a, joint)
    before = first_path[-1, :2] - first_path[-frames - 1, :2]
    after = path[-1, :2] - path[start, :2]
    cosine = np.dot(before, after) / (np.linalg.norm(before) * np.linalg.norm(after))
    assert cosine > np.cos(np.radians(20.0))  # on along the first motion's heading
    assert np.linalg.norm(path[-1, :2] - path[0, :2]) > np.linalg.norm(first_path[-1, :2] - first_path[0, :2])


def test_direct_concat_continues_from_where_the_first_stops(shared_data: Path) -> None:
    walk = motion(shared_data, WALK)
    joined = joining.concatenate(walk, walk)
    assert joined.frame_count == 2 * walk.frame_count
    joint = joining.body_joint(walk)
    assert joint is not None
    path, _ = joining.body_pose(joined, joint)
    steps = np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1)
    seam_step = steps[walk.frame_count - 1]
    assert seam_step <= 1.5 * np.max(steps[: walk.frame_count - 1])
    rotations_after = joined.rotations[walk.frame_count :]
    others = [i for i in range(len(walk.names)) if i != joining.carrier_joint(walk)]
    np.testing.assert_allclose(rotations_after[:, others], walk.rotations[:, others], atol=1e-12)


def test_markers_survive_concat_and_transition(shared_data: Path) -> None:
    walk = add_markers(motion(shared_data, WALK), [TimeMarker("strike", 0.5)])
    run = add_markers(motion(shared_data, RUN), [TimeMarker("jump", 0.3)])
    joined = joining.concatenate(walk, run, 0.2)
    offset = (walk.frame_count - 6) / walk.rate_hz
    assert [(m.name, round(m.time_s, 9)) for m in joined.markers] == [("strike", 0.5), ("jump", round(0.3 + offset, 9))]
    window = joining.transition(walk, run, 0.2)
    assert window.frame_count == 6
    with pytest.raises(FormatError, match="longer than"):
        joining.concatenate(walk, run, 2.0)


def test_cyclified_motion_loops_with_an_ordinary_step(shared_data: Path) -> None:
    for name, rate in ((WALK, 120.0), (RUN, 120.0), (AMC, 120.0)):
        loop = joining.cyclify(timing.resample(motion(shared_data, name), rate), 0.25)
        poses = ground_frame_positions(loop)
        steps = np.linalg.norm(np.diff(poses, axis=0), axis=2).max(axis=1)
        last_to_first = np.linalg.norm(poses[0] - poses[-1], axis=1).max()
        assert last_to_first <= 1.5 * np.median(steps), (name, last_to_first, np.median(steps))
    with pytest.raises(FormatError, match="too long"):
        joining.cyclify(motion(shared_data, WALK), 0.6)


# ------------------------------------------------------------------------------ markers, C3D


def test_sidecar_text_round_trips_and_rejects_bad_files() -> None:
    markers = [TimeMarker('Left "heel"', 0.25), TimeMarker("Right", 1.5)]
    assert parse_sidecar(format_sidecar(markers), "walk.markers.toml") == markers
    with pytest.raises(FormatError, match=r"walk.markers.toml: marker 1: time_s must be"):
        parse_sidecar('[[marker]]\nname = "a"\ntime_s = "soon"\n', "walk.markers.toml")
    with pytest.raises(FormatError, match="unknown key 'markers'"):
        parse_sidecar('[[markers]]\nname = "a"\ntime_s = 1\n', "walk.markers.toml")


def test_marker_operations_on_a_c3d_take(shared_data: Path) -> None:
    take = motion(shared_data, C3D)
    assert not take.rotates
    piece = timing.cut(take, 1.0, 2.0)
    assert piece.frame_count == 120
    np.testing.assert_array_equal(piece.positions, take.positions[120:240])
    slow = timing.resample(take, 60.0)
    np.testing.assert_array_equal(slow.positions, take.positions[::2])
    smooth = filtering.lowpass(take, 6.0)
    assert np.abs(np.diff(smooth.positions, n=2, axis=0)).sum() < np.abs(np.diff(take.positions, n=2, axis=0)).sum()
    warped = timing.warp(take, [(1.0, 2.0)])
    np.testing.assert_allclose(warped.positions[240], take.positions[120], atol=1e-12)
    joined = joining.concatenate(piece, piece, 0.1)
    assert joined.frame_count == 240 - 12
    np.testing.assert_array_equal(joined.positions[:108], piece.positions[:108])


def test_markers_survive_every_operation(shared_data: Path) -> None:
    walk = add_markers(motion(shared_data, WALK), [TimeMarker("strike", 0.3), TimeMarker("lift", 0.6)])
    names = ["strike", "lift"]
    for result in (
        timing.resample(walk, 120.0),
        filtering.lowpass(walk, 5.0),
        filtering.bands(walk, [1.0, 0.5, 1.0]),
        timing.warp(walk, [(0.3, 0.3)], [timing.Displacement("Hips", 0.5, move_m=(0.0, 0.0, 0.1))]),
        joining.cyclify(walk, 0.2),
        blending.blend([walk, walk]),
    ):
        assert [m.name for m in result.markers] == names
        assert [m.time_s for m in result.markers] == [0.3, 0.6]


def test_operands_with_other_rest_offsets_take_the_first_skeleton_with_a_note(shared_data: Path) -> None:
    walk = motion(shared_data, WALK)
    skeleton = walk.skeleton
    assert skeleton is not None
    joints = [
        dataclasses.replace(j, offset=(1.1 * j.offset[0], 1.1 * j.offset[1], 1.1 * j.offset[2]))
        for j in skeleton.joints
    ]
    longer = dataclasses.replace(skeleton, joints=tuple(joints))
    tall = walk.replace(name="tall.bvh", skeleton=longer)
    notes: list[str] = []
    result = blending.blend([walk, tall], notes=notes)
    assert result.skeleton is skeleton
    assert notes == [f"tall.bvh: its rest offsets differ from {walk.name}'s; the result has {walk.name}'s skeleton"]

"""The BVH module on its own: text round trips, exact axis mapping of euler angles, bad files."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from capd.errors import FormatError
from capd.formats.bvh import (
    BvhFile,
    BvhJoint,
    axis_matrix,
    bvh_to_take,
    euler_to_internal,
    format_bvh,
    parse_bvh,
    rotations_to_internal,
    take_to_bvh,
)

ODD = """HIERARCHY
ROOT hips
{
  OFFSET 1 2 3
  CHANNELS 6 Zposition Xposition Yposition Yrotation Xrotation Zrotation
  JOINT leg
  {
    OFFSET 0 -40 0
    CHANNELS 2 Xrotation Zrotation
    End Site
    {
      OFFSET 0 -45 0
    }
  }
  JOINT tail
  {
    OFFSET 0 0 -10
    CHANNELS 3 Zrotation Yrotation Xrotation
  }
}
ROOT prop
{
  OFFSET 100 0 0
  CHANNELS 3 Xposition Yposition Zposition
}
MOTION
Frames: 2
Frame Time: 0.02
5 10 90 30 -20 10 45 -5 1 2 3 7 8 9
-5 12 91 31 -21 11 40 -6 2 3 4 8 9 10
"""


@given(
    st.sampled_from(["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]),
    st.lists(st.floats(-179, 179), min_size=3, max_size=3),
    st.sampled_from(["y", "z"]),
)
def test_euler_angles_restated_about_capd_axes_are_the_same_rotation(order: str, angles: list[float], up: str) -> None:
    axes = axis_matrix(up)
    internal_order, signs = euler_to_internal(order, axes)
    in_file = Rotation.from_euler(order, angles, degrees=True)
    expected = Rotation.from_quat(rotations_to_internal(in_file, axes))
    restated = Rotation.from_euler(internal_order, np.array(angles) * signs, degrees=True)
    assert expected.approx_equal(restated, atol=1e-9)


def test_any_channel_order_multiple_roots_and_partial_rotations_round_trip() -> None:
    bvh = parse_bvh(ODD, "odd.bvh")
    assert [j.name for j in bvh.joints] == ["hips", "leg", "tail", "prop"]
    assert bvh.joints[1].rotation_order == "XZ"
    assert bvh.joints[2].end_site is None
    take = bvh_to_take(bvh, "odd.bvh")
    back = take_to_bvh(take, "odd.bvh")
    np.testing.assert_allclose(back.values, bvh.values, atol=1e-9)
    assert [j.channels for j in back.joints] == [j.channels for j in bvh.joints]
    again = parse_bvh(format_bvh(back))
    np.testing.assert_allclose(again.values, bvh.values, atol=1e-6)
    hips = take.frames.positions[0, 0]
    np.testing.assert_allclose(hips, [0.10, -0.05, 0.90])  # x = Xposition, Y up → Z up, cm → m


def test_units_and_up_axis_follow_the_options() -> None:
    bvh = parse_bvh(ODD)
    in_metres_z_up = bvh_to_take(bvh, "odd", length_unit="m", up="z")
    np.testing.assert_allclose(in_metres_z_up.frames.positions[0, 0], [10.0, 90.0, 5.0])
    assert in_metres_z_up.header.source["up"] == "z"
    back = take_to_bvh(in_metres_z_up, "odd")
    np.testing.assert_allclose(back.values, bvh.values, atol=1e-9)


def test_rewriting_in_another_order_keeps_every_joint_where_it_was() -> None:
    take = bvh_to_take(parse_bvh(ODD), "odd")
    joints = take.frames.joints
    assert joints is not None
    three_channel = [i for i, name in enumerate(joints.names) if name != "leg"]
    reordered = take_to_bvh(take, "odd", order="YZX")
    again = bvh_to_take(parse_bvh(format_bvh(reordered)), "odd")
    np.testing.assert_allclose(again.frames.positions, take.frames.positions, atol=1e-7)
    assert again.frames.joints is not None
    original = Rotation.from_quat(joints.local_rotations[:, three_channel].reshape(-1, 4))
    restated = Rotation.from_quat(again.frames.joints.local_rotations[:, three_channel].reshape(-1, 4))
    assert np.all((original.inv() * restated).magnitude() < 1e-6)


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("MOTION\nFrames: 1\n", "does not start with HIERARCHY"),
        (ODD.replace("CHANNELS 2 Xrotation Zrotation", "CHANNELS 2 Xrotation Wrotation"), "channels"),
        (ODD.replace("Frames: 2", "Frames: 3"), "header says 3 frames"),
        (ODD.replace("OFFSET 0 -40 0", "OFFSET 0 -40 zero"), "expected a number"),
        (ODD.replace("Frame Time: 0.02", "Frame Time: 0"), "frame time"),
        (ODD.replace("-5 12 91", "-5 nan 91"), "nan"),
        (ODD[: ODD.index("JOINT tail")], "ends where"),
    ],
)
def test_bad_bvh_text_names_the_problem(text: str, problem: str) -> None:
    with pytest.raises(FormatError, match=problem) as caught:
        parse_bvh(text, "bad.bvh")
    assert caught.value.path == "bad.bvh"


def test_a_take_without_a_skeleton_cannot_become_bvh() -> None:
    take = bvh_to_take(parse_bvh(ODD), "odd")
    take.header.skeleton = None
    with pytest.raises(FormatError, match="no skeleton"):
        take_to_bvh(take, "out.bvh")


@st.composite
def bvh_files(draw: st.DrawFn) -> BvhFile:
    count = draw(st.integers(1, 6))
    joints = []
    for index in range(count):
        parent = -1 if index == 0 else draw(st.integers(-1, index - 1))
        rotations = draw(st.permutations(["Xrotation", "Yrotation", "Zrotation"]))
        positions = draw(st.permutations(["Xposition", "Yposition", "Zposition"]))
        channels = tuple(rotations) if draw(st.booleans()) and parent >= 0 else tuple(positions + rotations)
        offset = tuple(draw(st.lists(st.floats(-50, 50), min_size=3, max_size=3)))
        site = tuple(draw(st.lists(st.floats(-20, 20), min_size=3, max_size=3))) if draw(st.booleans()) else None
        joints.append(BvhJoint(f"j{index}", parent, offset, channels, site))  # type: ignore[arg-type]
    width = sum(len(j.channels) for j in joints)
    frames = draw(st.integers(1, 4))
    values = np.array(draw(st.lists(st.floats(-170, 170), min_size=frames * width, max_size=frames * width)))
    return BvhFile(tuple(joints), 1 / 30, values.reshape(frames, width))


@given(bvh_files(), st.sampled_from(["cm", "mm", "in"]), st.sampled_from(["y", "z"]))
def test_any_bvh_round_trips_through_a_take_within_1e_4(bvh: BvhFile, unit: str, up: str) -> None:
    text = format_bvh(bvh)
    parsed = parse_bvh(text)
    back = take_to_bvh(bvh_to_take(parsed, "any.bvh", length_unit=unit, up=up), "any.bvh")
    again = parse_bvh(format_bvh(back))
    order = {j.name: i for i, j in enumerate(parsed.joints)}
    assert sorted(order) == sorted(j.name for j in again.joints)
    np.testing.assert_allclose(again.values, parsed.values, rtol=0, atol=1e-4)
    for joint in again.joints:
        source = parsed.joints[order[joint.name]]
        assert joint.channels == source.channels
        np.testing.assert_allclose(joint.offset, source.offset, rtol=0, atol=1e-4)

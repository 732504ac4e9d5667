"""VMC Performer output: a BVH pose through Unity's frame and back within 0.01°, the default rig's bones,
python-osc's server decoding every message, 1200-byte bundles."""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_packet import OscPacket
from pythonosc.osc_server import BlockingOSCUDPServer
from scipy.spatial.transform import Rotation

from capd.clock import FakeClock
from capd.commands.run import rig_config
from capd.config import default_config
from capd.errors import SkeletonError
from capd.frame import Channel, ChannelKind, Frame, JointFrame, RigLayout
from capd.outputs.vmc import (
    HUMAN_BODY_BONES,
    VMC_PORT,
    VmcOptions,
    VmcOutput,
    from_unity_rotation,
    to_unity_position,
    to_unity_rotation,
)
from tests.osc_receiver import OscReceiver

BVH_TO_CAPD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # capd (x, y, z) = BVH (z, x, y)
BANDAI_TO_UNITY = {
    "Hips": "Hips",
    "Spine": "Spine",
    "Chest": "Chest",
    "Neck": "Neck",
    "Head": "Head",
    "Shoulder_L": "LeftShoulder",
    "UpperArm_L": "LeftUpperArm",
    "LowerArm_L": "LeftLowerArm",
    "Hand_L": "LeftHand",
    "Shoulder_R": "RightShoulder",
    "UpperArm_R": "RightUpperArm",
    "LowerArm_R": "RightLowerArm",
    "Hand_R": "RightHand",
    "UpperLeg_L": "LeftUpperLeg",
    "LowerLeg_L": "LeftLowerLeg",
    "Foot_L": "LeftFoot",
    "Toes_L": "LeftToes",
    "UpperLeg_R": "RightUpperLeg",
    "LowerLeg_R": "RightLowerLeg",
    "Foot_R": "RightFoot",
    "Toes_R": "RightToes",
}
FRAME_INDEX = 17


def python_osc_server_messages(
    server: BlockingOSCUDPServer, messages: list[tuple[str, list[Any]]], expected: int
) -> None:
    """Let python-osc's own server decode datagrams already waiting, until ``expected`` messages."""
    server.timeout = 0.5
    deadline = time.monotonic() + 10
    while len(messages) < expected and time.monotonic() < deadline:
        server.handle_request()


def server_and_messages() -> tuple[BlockingOSCUDPServer, list[tuple[str, list[Any]]]]:
    messages: list[tuple[str, list[Any]]] = []
    dispatcher = Dispatcher()
    dispatcher.set_default_handler(lambda address, *args: messages.append((address, list(args))))
    return BlockingOSCUDPServer(("127.0.0.1", 0), dispatcher), messages


def parse_bvh(path: Path) -> tuple[list[str], list[int], list[list[str]], np.ndarray]:
    """Joint names, parent indices, channel names per joint and the motion (frames × channels)."""
    names: list[str] = []
    parents: list[int] = []
    channels: list[list[str]] = []
    stack: list[int] = []
    words = path.read_text().split("MOTION")
    pending: int | None = None
    for line in words[0].splitlines():
        tokens = line.split()
        if not tokens:
            continue
        if tokens[0] in ("ROOT", "JOINT"):
            names.append(tokens[1])
            parents.append(stack[-1] if stack else -1)
            channels.append([])
            pending = len(names) - 1
        elif tokens[0] == "End":
            pending = None
        elif tokens[0] == "{":
            stack.append(pending if pending is not None else -2)
        elif tokens[0] == "}":
            stack.pop()
        elif tokens[0] == "CHANNELS" and pending is not None:
            channels[pending] = tokens[2:]
    motion_lines = words[1].strip().splitlines()[2:]
    motion = np.array([[float(v) for v in line.split()] for line in motion_lines])
    return names, parents, channels, motion


def bvh_pose(path: Path, frame: int) -> tuple[list[str], list[int], dict[str, tuple[str, np.ndarray]], list[Rotation]]:
    """Per joint: (Euler order, angles in degrees) as the file has them, and global rotations in capd axes."""
    names, parents, channels, motion = parse_bvh(path)
    values = motion[frame]
    column = 0
    euler: dict[str, tuple[str, np.ndarray]] = {}
    globals_: list[Rotation] = []
    to_capd = Rotation.from_matrix(BVH_TO_CAPD)
    for j, name in enumerate(names):
        joint_channels = channels[j]
        angles = [values[column + k] for k, c in enumerate(joint_channels) if c.endswith("rotation")]
        order = "".join(c[0] for c in joint_channels if c.endswith("rotation"))
        column += len(joint_channels)
        euler[name] = (order, np.array(angles))
        local_bvh = Rotation.from_euler(order, angles, degrees=True)
        local = to_capd * local_bvh * to_capd.inv()
        globals_.append(local if parents[j] < 0 else globals_[parents[j]] * local)
    return names, parents, euler, globals_


def bandai_bones_sdf(tmp_path: Path) -> Path:
    lines = [
        "[skeleton]",
        'extends = "unity-humanoid"',
        "",
        "[sources.bandai]",
        'kind = "joints"',
        "[sources.bandai.joints]",
        *(f'{k} = "{v}"' for k, v in BANDAI_TO_UNITY.items()),
    ]
    path = tmp_path / "bandai-unity.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_bvh_pose_through_unitys_frame_comes_back_within_a_hundredth_of_a_degree(
    tmp_path: Path, shared_data: Path, fake_clock: FakeClock
) -> None:
    names, parents, euler, globals_ = bvh_pose(shared_data / "bvh" / "bandai_walk_normal_002.bvh", FRAME_INDEX)
    count = len(names)
    joints = JointFrame(
        names=names,
        positions=np.tile([0.1, -0.2, 0.93], (count, 1)),
        local_rotations=np.tile([0.0, 0.0, 0.0, 1.0], (count, 1)),
        global_rotations=np.array([g.as_quat() for g in globals_]),
        euler_deg=np.zeros((count, 3)),
        euler_orders=["ZXY"] * count,
        valid=np.ones(count, dtype=bool),
    )
    frame = Frame.empty(0, seq=1, t_host_ns=fake_clock.now_ns())
    frame.joints = joints
    server, messages = server_and_messages()
    options = VmcOptions(
        destinations=[f"127.0.0.1:{server.server_address[1]}"],
        bones=str(bandai_bones_sdf(tmp_path)),
        joints_source="bandai",
        sensors="",
    )
    output = VmcOutput(options, RigLayout("bvh", []), fake_clock)
    output.open()
    try:
        output.send(frame)
        python_osc_server_messages(server, messages, 24)
    finally:
        output.close()
        server.server_close()
    bones = {args[0]: args[1:] for address, args in messages if address == "/VMC/Ext/Bone/Pos"}
    assert set(BANDAI_TO_UNITY.values()) <= set(bones)
    to_capd = Rotation.from_matrix(BVH_TO_CAPD)
    worst = 0.0
    for bvh_name, bone in BANDAI_TO_UNITY.items():
        ux, uy, uz, uw = bones[bone][3:7]
        capd_local = Rotation.from_quat(from_unity_rotation((ux, uy, uz, uw)))
        back_in_bvh = to_capd.inv() * capd_local * to_capd
        order, angles = euler[bvh_name]
        j = names.index(bvh_name)
        if bone == "Hips":  # Unity's hips are the root bone: the BVH's root rotation is folded in
            parent = to_capd.inv() * globals_[parents[j]] * to_capd
            original = parent * Rotation.from_euler(order, angles, degrees=True)
        else:
            original = Rotation.from_euler(order, angles, degrees=True)
            assert back_in_bvh.as_euler(order, degrees=True) == pytest.approx(angles, abs=0.01)  # type: ignore[call-overload]
        worst = max(worst, float(np.degrees((original.inv() * back_in_bvh).magnitude())))
    assert worst < 0.01
    hips = bones["Hips"][:3]
    assert hips == pytest.approx(to_unity_position(0.1, -0.2, 0.93), abs=1e-6)


def test_unity_frame_rotations_turn_vectors_as_capds_do() -> None:
    # A quarter turn to the left about capd's up axis is a quarter turn about Unity's Y, negative
    # (Unity turns clockwise seen from above, being left-handed): forward (Unity +Z) goes to Unity -X.
    x, y, z, w = Rotation.from_euler("z", 90, degrees=True).as_quat().tolist()
    unity = Rotation.from_quat(to_unity_rotation((x, y, z, w)))
    assert unity.apply([0.0, 0.0, 1.0]) == pytest.approx([-1.0, 0.0, 0.0], abs=1e-12)
    assert unity.as_rotvec() == pytest.approx([0.0, -np.pi / 2, 0.0])


def test_the_default_rigs_four_sensors_drive_hips_head_and_hands(fake_clock: FakeClock) -> None:
    layout = _default_layout()
    server, messages = server_and_messages()
    output = VmcOutput(VmcOptions(destinations=[f"127.0.0.1:{server.server_address[1]}"]), layout, fake_clock)
    rotations = Rotation.from_euler("ZXY", [[30, 0, 0], [45, 10, 0], [0, 90, 0], [-20, 0, 15]], degrees=True)
    frame = Frame.empty(4, seq=3, t_host_ns=fake_clock.now_ns())
    frame.rotations[:] = rotations.as_quat()
    frame.positions[0] = (0.2, 0.1, 1.0)
    frame.valid[:] = True
    output.open()
    try:
        output.send(frame)
        python_osc_server_messages(server, messages, 24)
    finally:
        output.close()
        server.server_close()
    addresses = [a for a, _ in messages]
    assert addresses.count("/VMC/Ext/Bone/Pos") == len(output.bone_map.names)
    assert {"/VMC/Ext/Root/Pos", "/VMC/Ext/OK", "/VMC/Ext/T"} <= set(addresses)
    bones = {args[0]: args[1:] for address, args in messages if address == "/VMC/Ext/Bone/Pos"}
    assert set(bones) <= set(HUMAN_BODY_BONES)
    hips = rotations[0]

    def local_of(bone: str) -> Rotation:
        ux, uy, uz, uw = bones[bone][3:7]
        return Rotation.from_quat(from_unity_rotation((ux, uy, uz, uw)))

    for bone, sensor in (("Hips", 0), ("Head", 1), ("LeftHand", 2), ("RightHand", 3)):
        expected = rotations[sensor] if bone == "Hips" else hips.inv() * rotations[sensor]
        assert np.degrees((expected.inv() * local_of(bone)).magnitude()) < 0.01
    assert np.degrees(local_of("Spine").magnitude()) < 1e-6
    assert bones["Hips"][:3] == pytest.approx([-0.1, 1.0, 0.2], abs=1e-6)
    ok = next(args for address, args in messages if address == "/VMC/Ext/OK")
    assert ok[0] == 1


def _default_layout() -> RigLayout:
    """The default rig's layout, as the pipeline names its channels (``<device>-<station>``)."""
    (device,) = default_config().devices
    channels = [Channel(f"{device.name}-{i}", ChannelKind.SENSOR, device.name, i) for i in range(1, 5)]
    return RigLayout("default", channels)


def test_bundles_stay_within_1200_bytes_and_the_default_port_is_the_marionettes(fake_clock: FakeClock) -> None:
    assert VmcOptions().destinations == [f"127.0.0.1:{VMC_PORT}"] and VMC_PORT == 39539
    output = VmcOutput(VmcOptions(), _default_layout(), fake_clock)
    frame = Frame.empty(4, seq=1, t_host_ns=fake_clock.now_ns())
    datagrams = output.encode(frame, 1)
    assert len(datagrams) >= 2
    assert all(len(d) <= 1200 for d in datagrams)
    decoded = [m.message.address for d in datagrams for m in OscPacket(d).messages]
    assert decoded[-3:] == ["/VMC/Ext/Root/Pos", "/VMC/Ext/OK", "/VMC/Ext/T"]


def test_a_bones_sdf_with_a_name_unity_does_not_have_is_refused(tmp_path: Path, fake_clock: FakeClock) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(
        '[skeleton]\nextends = "unity-humanoid"\n[joints]\nTail = { offset = [0, 0, -0.1] }\n'
        '[links]\nTailBone = { from = "Hips", to = "Tail" }\n'
    )
    with pytest.raises(SkeletonError, match="Tail"):
        VmcOutput(VmcOptions(bones=str(path)), RigLayout("r", []), fake_clock)


def test_the_config_names_skeleton_files_that_do_not_exist() -> None:
    problems = VmcOptions(bones="no-such-bones", sensors="no-such-rig").check()
    assert [p.where for p in problems] == ["bones", "sensors"]
    assert VmcOptions(sensors="").check() == []


@pytest.mark.slow
def test_capd_run_with_vmc_streams_the_default_rigs_bones_out_of_the_box() -> None:
    receiver = OscReceiver()
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "capd",
            "run",
            "--vmc",
            f"127.0.0.1:{receiver.port}",
            "--http",
            "127.0.0.1:0",
            "--control",
            "127.0.0.1:0",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        bones = receiver.wait_for("/VMC/Ext/Bone/Pos", 3 * 21)
        receiver.wait_for("/VMC/Ext/OK", 2)
    finally:
        process.send_signal(signal.SIGTERM)
        _, err = process.communicate(timeout=10)
        receiver.close()
    assert process.returncode == 0, err
    moving = {args[0] for args in bones if args[4:8] != [0.0, 0.0, 0.0, 1.0]}
    assert {"Hips", "Head", "LeftHand", "RightHand"} <= moving
    assert moving <= {"Hips", "Head", "LeftHand", "RightHand"}


def test_run_options_add_a_vmc_output_and_move_the_http_api() -> None:
    args = argparse.Namespace(config=None, device=[], osc=[], vmc=["127.0.0.1:39555"], http="127.0.0.1:18740")
    config = rig_config(args)
    (vmc,) = [o.options for o in config.outputs if o.spec.kind == "vmc"]
    assert vmc.destinations == ["127.0.0.1:39555"]
    assert config.section("http").listen == "127.0.0.1:18740"
    assert [o.spec.kind for o in default_config().outputs] == ["osc", "vmc"]


def test_a_sensors_sdf_without_a_sensors_source_is_refused(fake_clock: FakeClock) -> None:
    with pytest.raises(SkeletonError, match="no sensors source"):
        VmcOutput(VmcOptions(sensors="capd-human"), _default_layout(), fake_clock)

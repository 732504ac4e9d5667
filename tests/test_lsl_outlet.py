"""The LSL output read by a real pylsl inlet: its meta-data, its timestamps and every frame of a
16-sensor Liberty at 240 Hz."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pylsl
import pytest

from capd.clock import MonotonicClock
from capd.config import build_config
from capd.drivers.lsl import protocol as lp
from capd.frame import Channel, ChannelKind, Frame, JointFrame, RigLayout
from capd.outputs.lsl import LslOutlet, LslOutputOptions
from capd.pipeline import Pipeline
from capd.rig import build_rig
from tests import lsl_env

SENSORS = 16
WAIT_S = 20.0
QUIET = {"http": {"enabled": False}, "control": {"enabled": False}, "discovery": {"enabled": False}}


class Capture:
    """A sink that keeps every frame's sequence, host time and positions (an attached output)."""

    name = "capture"

    def __init__(self) -> None:
        self.frames: list[tuple[int, int, np.ndarray]] = []
        self.enough = threading.Event()
        self.wanted = 0

    def open(self) -> None:
        return None

    def send(self, frame: Frame) -> None:
        self.frames.append((frame.seq, frame.t_host_ns, frame.positions.copy()))
        if len(self.frames) >= self.wanted:
            self.enough.set()

    def worker(self) -> Callable[[threading.Event], None] | None:
        return None

    def status(self) -> dict[str, Any]:
        return {"name": self.name}

    def close(self) -> None:
        return None


def lsl_minus_monotonic() -> float:
    """LSL's clock less time.monotonic, measured here independently of the output's own figure."""
    best = (1.0, 0.0)
    for _ in range(50):
        before = time.monotonic()
        lsl = pylsl.local_clock()
        after = time.monotonic()
        best = min(best, (after - before, lsl - (before + after) / 2))
    return best[1]


def test_lsl_clock_is_the_monotonic_clock_on_linux() -> None:
    # pylsl.local_clock is std::chrono::steady_clock, CLOCK_MONOTONIC on Linux, as is
    # time.monotonic: the same clock, so a frame's t_host_ns is its LSL time without conversion.
    assert abs(lsl_minus_monotonic()) < 1e-4


def liberty_rig(name: str, source_id: str) -> Pipeline:
    config = build_config(
        {
            **QUIET,
            "rig": {"name": "studio", "rate_hz": 240.0},  # the rig's rate is the stream's nominal rate
            "device": [
                {
                    "name": "lib",
                    "driver": "liberty",
                    "link": f"sim://liberty?sensors={SENSORS}&usb=1",
                    "sensors": list(range(1, SENSORS + 1)),
                }
            ],
            "output": [{"kind": "lsl", "name": name, "source_id": source_id, "compensated_lag_s": 0.002}],
        },
        "(test)",
    )
    return Pipeline(build_rig(config, MonotonicClock()))


def resolve(name: str) -> Any:
    found = pylsl.resolve_byprop("name", name, 1, WAIT_S)
    assert found, f"stream {name} not found"
    return found[0]


def test_a_real_inlet_gets_the_mocap_meta_data() -> None:
    name, source_id = lsl_env.unique("meta"), lsl_env.unique("capd-meta")
    with liberty_rig(name, source_id):
        inlet = pylsl.StreamInlet(resolve(name))
        info = inlet.info(WAIT_S)
        xml = info.as_xml()
        inlet.close_stream()
    assert (info.name(), info.type(), info.source_id()) == (name, "MoCap", source_id)
    assert info.nominal_srate() == 240.0
    assert info.channel_format() == pylsl.cf_float32
    assert info.channel_count() == SENSORS * 9
    desc = info.desc()
    channel = desc.child("channels").child("channel")
    first = []
    for _ in range(9):
        first.append(
            (
                channel.child_value("label"),
                channel.child_value("object"),
                channel.child_value("type"),
                channel.child_value("unit"),
            )
        )
        channel = channel.next_sibling()
    assert first == [
        ("lib-1_X", "lib-1", "PositionX", "meters"),
        ("lib-1_Y", "lib-1", "PositionY", "meters"),
        ("lib-1_Z", "lib-1", "PositionZ", "meters"),
        ("lib-1_qA", "lib-1", "OrientationA", "normalized"),
        ("lib-1_qB", "lib-1", "OrientationB", "normalized"),
        ("lib-1_qC", "lib-1", "OrientationC", "normalized"),
        ("lib-1_qD", "lib-1", "OrientationD", "normalized"),
        ("lib-1_valid", "lib-1", "Confidence", "normalized"),
        ("lib-1_filled", "lib-1", "Confidence", "normalized"),
    ]
    acquisition = desc.child("acquisition")
    assert acquisition.child_value("manufacturer") == "Polhemus"
    assert acquisition.child_value("model") == "liberty"
    assert float(acquisition.child_value("compensated_lag")) == pytest.approx(0.002)
    markers = desc.child("setup").child("markers")
    labels = []
    marker = markers.child("marker")
    while not marker.empty():
        labels.append((marker.child_value("label"), marker.child_value("kind")))
        marker = marker.next_sibling()
    assert labels == [(f"lib-{i}", "sensor") for i in range(1, SENSORS + 1)]
    parsed = lp.parse_info(xml)  # and capd's own reader finds every sensor in it
    assert [o.name for o in parsed.objects] == [f"lib-{i}" for i in range(1, SENSORS + 1)]


def test_every_frame_arrives_in_order_stamped_with_its_acquisition_time() -> None:
    name = lsl_env.unique("frames")
    offset = lsl_minus_monotonic()
    frames_wanted = 480  # two seconds at 240 Hz
    capture = Capture()
    capture.wanted = frames_wanted
    with liberty_rig(name, lsl_env.unique("capd-frames")) as pipeline:
        outlet = pipeline.outputs[0]
        assert isinstance(outlet, LslOutlet)
        inlet = pylsl.StreamInlet(resolve(name), max_buflen=60)
        inlet.open_stream(WAIT_S)
        pipeline.attach_output(capture)  # every frame from here on must reach the inlet
        assert capture.enough.wait(WAIT_S), f"{len(capture.frames)} frames in {WAIT_S} s"
        pipeline.detach_output(capture)
        last_stamp = outlet.lsl_time(capture.frames[-1][1])
        values: list[np.ndarray] = []
        stamps: list[float] = []
        deadline = time.monotonic() + WAIT_S
        while (not stamps or stamps[-1] < last_stamp) and time.monotonic() < deadline:
            chunk, times = inlet.pull_chunk(timeout=0.2, max_samples=1024, as_numpy=True)
            values += list(chunk)
            stamps += list(times)
        inlet.close_stream()
    assert stamps, "the inlet received nothing"
    received = np.array(stamps)
    # Each captured frame, in order, is one received sample: find where the capture began.
    captured = np.array([t for _, t, _ in capture.frames]) / 1e9 + offset
    start = int(np.argmin(np.abs(received - captured[0])))
    matched = received[start : start + len(captured)]
    assert len(matched) == len(captured), f"only {len(matched)} of {len(captured)} frames arrived"
    seqs = [seq for seq, _, _ in capture.frames]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # the rig lost no frame either
    assert np.max(np.abs(matched - captured)) < 1e-3  # the acquisition time on LSL's clock
    assert np.all(np.diff(matched) >= 0)  # frames read in one USB transfer share their arrival time
    for k, (_, _, positions) in enumerate(capture.frames):
        row = values[start + k]
        np.testing.assert_allclose(row[0::9][:SENSORS], positions[:, 0].astype(np.float32), atol=1e-6)


def test_joints_go_out_as_a_second_stream() -> None:
    layout = RigLayout("body", [Channel("head", ChannelKind.SENSOR, "fastrak", 1)])
    name = lsl_env.unique("joints")
    outlet = LslOutlet(LslOutputOptions(name=name, joints=True), layout, MonotonicClock())
    outlet.open()
    names = ["pelvis", "spine"]

    def frame(k: int) -> Frame:
        result = Frame.empty(1, k, time.monotonic_ns())
        result.valid[:] = True
        rotations = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1))
        result.joints = JointFrame(
            names,
            np.full((2, 3), float(k)),
            rotations,
            rotations,
            np.zeros((2, 3)),
            ["ZXY", "ZXY"],
            np.array([True, False]),
        )
        return result

    try:
        outlet.send(frame(0))  # the joints stream starts with the first frame that has joints
        info = resolve(f"{name}-joints")
        inlet = pylsl.StreamInlet(info)
        xml = inlet.info(WAIT_S).as_xml()
        inlet.open_stream(WAIT_S)
        values: list[np.ndarray] = []
        deadline = time.monotonic() + WAIT_S
        k = 1
        while len(values) < 10 and time.monotonic() < deadline:
            outlet.send(frame(k))
            k += 1
            chunk, _ = inlet.pull_chunk(timeout=0.05, max_samples=64, as_numpy=True)
            values += list(chunk)
        inlet.close_stream()
    finally:
        outlet.close()
    stream = lp.parse_info(xml)
    assert [(o.name, o.kind) for o in stream.objects] == [("pelvis", ChannelKind.JOINT), ("spine", ChannelKind.JOINT)]
    assert stream.source_id == f"{outlet.source_id}:joints"
    assert len(values) >= 10
    pose = lp.read_pose(stream.objects[0], values[-1].tolist())
    assert pose.valid and pose.position[0] >= 1.0
    assert not lp.read_pose(stream.objects[1], values[-1].tolist()).valid
    assert outlet.status()["joint_samples"] == k

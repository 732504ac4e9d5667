"""The lsl:// device family against a real pylsl outlet of another app: its markers become a rig's
channels on this host's clock, every sample a frame; and a take of it replays through the same
driver from its raw packets."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pylsl
import pytest

from capd.clock import MonotonicClock
from capd.config import build_config
from capd.drivers.lsl import protocol as lp
from capd.drivers.lsl.driver import PacketDecoder
from capd.drivers.lsl.link import LslLink
from capd.frame import Frame
from capd.pipeline import Pipeline
from capd.rig import build_rig
from capd.takes.reader import read_take
from tests import lsl_env

WAIT_S = 20.0
SAMPLES = 300
AGE_S = 0.5  # the app says each sample was acquired this long before it pushed it
SCHEDULING_S = 0.05  # how late a loaded machine may wake a reader (it stamps arrivals late by as much)
QUIET = {"http": {"enabled": False}, "control": {"enabled": False}, "discovery": {"enabled": False}}


class Capture:
    name = "capture"

    def __init__(self, wanted: int) -> None:
        self.frames: list[Frame] = []
        self.wanted = wanted
        self.enough = threading.Event()

    def open(self) -> None:
        return None

    def send(self, frame: Frame) -> None:
        self.frames.append(frame)
        if len(self.frames) >= self.wanted:
            self.enough.set()

    def worker(self) -> Callable[[threading.Event], None] | None:
        return None

    def status(self) -> dict[str, Any]:
        return {"name": self.name}

    def close(self) -> None:
        return None


def optical_app(name: str) -> Any:
    """A pylsl outlet as another app would make one: two markers in millimetres, no confidence."""
    info = pylsl.StreamInfo(name, "MoCap", 6, 100.0, pylsl.cf_float32, lsl_env.unique("app"))
    channels = info.desc().append_child("channels")
    for marker in ("RASI", "LASI"):
        for axis in "XYZ":
            channel = channels.append_child("channel")
            channel.append_child_value("label", f"{marker}_{axis}")
            channel.append_child_value("marker", marker)
            channel.append_child_value("type", f"Position{axis}")
            channel.append_child_value("unit", "mm")
    return pylsl.StreamOutlet(info)


def rig(name: str, folder: Path) -> Pipeline:
    config = build_config(
        {
            **QUIET,
            "rig": {"name": "remote"},
            "device": [
                {
                    "name": "cams",
                    "driver": "lsl",
                    "link": f"lsl://type=MoCap&name={name}",
                    "objects": ["LASI", "RASI"],
                    "kind": "marker",
                }
            ],
            "output": [{"kind": "take", "folder": str(folder), "name": "remote"}],
        },
        "(test)",
    )
    return Pipeline(build_rig(config, MonotonicClock()))


def wait_connected(pipeline: Pipeline) -> None:
    deadline = time.monotonic() + WAIT_S
    while pipeline.devices[0].runner.status.state.value != "streaming":
        assert time.monotonic() < deadline, pipeline.devices[0].runner.status.as_dict()
        pipeline.stop_event.wait(0.05)


def test_another_apps_markers_are_a_rigs_channels_on_this_hosts_clock(tmp_path: Path) -> None:
    name = lsl_env.unique("cams")
    outlet = optical_app(name)
    capture = Capture(SAMPLES)
    pushed: list[int] = []
    with rig(name, tmp_path) as pipeline:
        wait_connected(pipeline)
        assert outlet.wait_for_consumers(WAIT_S)
        pipeline.attach_output(capture)
        offset = pylsl.local_clock() - time.monotonic()
        for k in range(SAMPLES):
            now = time.monotonic_ns()
            pushed.append(now - round(AGE_S * 1e9))
            outlet.push_sample([k, 2.0 * k, 0.0, 1000.0 + k, 0.0, float("nan")], now / 1e9 + offset - AGE_S)
            pipeline.stop_event.wait(0.002)
        assert capture.enough.wait(WAIT_S), f"{len(capture.frames)} of {SAMPLES} samples became frames"
        pipeline.detach_output(capture)
        status = pipeline.devices[0].runner.status
    frames = capture.frames
    assert pipeline.layout.names == ["cams-1", "cams-2"]
    lasi = np.array([f.positions[0] for f in frames])
    rasi = np.array([f.positions[1] for f in frames])
    np.testing.assert_allclose(rasi[:, 0] * 1000, np.arange(SAMPLES), atol=1e-3)  # every sample, in order
    np.testing.assert_allclose(rasi[:, 1], 2 * rasi[:, 0], atol=1e-6)  # millimetres became metres
    assert all(f.valid[1] for f in frames)
    assert not any(f.valid[0] for f in frames)  # LASI's Z is NaN: the app did not see it
    assert lasi[0, 0] == pytest.approx(1.0)
    # Each frame carries the acquisition time the app gave, on this host's clock, not its arrival
    # time: the app's half-second age is taken off, to within how late the machine woke the reader
    # (a fraction of a millisecond when idle; any device's arrival stamp is that late too).
    errors_s = np.abs(np.array([f.t_host_ns for f in frames]) - np.array(pushed)) / 1e9
    assert np.max(errors_s) < SCHEDULING_S
    assert status.model is not None and name in status.model
    assert status.extra["missing_objects"] == []


def test_a_take_of_an_lsl_device_replays_from_its_raw_packets(tmp_path: Path) -> None:
    name = lsl_env.unique("cams")
    outlet = optical_app(name)
    with rig(name, tmp_path) as pipeline:
        wait_connected(pipeline)
        assert outlet.wait_for_consumers(WAIT_S)
        take = pipeline.outputs[0]
        for k in range(100):
            outlet.push_sample([k, 0.0, 0.0, 1000.0 + k, 0.0, 0.0])
            pipeline.stop_event.wait(0.002)
        deadline = time.monotonic() + WAIT_S
        while take.status()["frames"] + take.status()["queued"] < 100:
            assert time.monotonic() < deadline, take.status()
            pipeline.stop_event.wait(0.05)
    recorded = read_take(tmp_path / "remote.take")
    assert recorded.raw and recorded.raw[0].data.startswith(b"LSLD")
    replayed = build_config(
        {
            **QUIET,
            "rig": {"name": "again"},
            "device": [
                {
                    "name": "cams",
                    "driver": "lsl",
                    "link": f"replay://{tmp_path / 'remote.take'}",
                    "objects": ["LASI", "RASI"],
                    "kind": "marker",
                }
            ],
        },
        "(test)",
    )
    capture = Capture(recorded.frame_count)
    with Pipeline(build_rig(replayed, MonotonicClock())) as again:
        again.attach_output(capture)
        assert capture.enough.wait(WAIT_S), f"{len(capture.frames)} of {recorded.frame_count} frames replayed"
        again.detach_output(capture)
    np.testing.assert_allclose(
        [f.positions[0, 0] for f in capture.frames[: recorded.frame_count]], recorded.frames.positions[:, 0, 0]
    )


def test_the_simulated_sender_streams_the_performer_through_a_real_lsl_stream() -> None:
    config = build_config(
        {
            **QUIET,
            "rig": {"name": "sim"},
            "device": [
                {"name": "body", "driver": "lsl", "link": "sim://lsl?objects=2&rate=120", "objects": ["sim-1", "sim-2"]}
            ],
        },
        "(test)",
    )
    capture = Capture(60)
    with Pipeline(build_rig(config, MonotonicClock())) as pipeline:
        pipeline.attach_output(capture)
        assert capture.enough.wait(WAIT_S), f"{len(capture.frames)} frames in {WAIT_S} s"
        pipeline.detach_output(capture)
    frames = capture.frames[-30:]
    assert all(f.valid.all() for f in frames)
    hips = np.array([f.positions[0] for f in frames])
    assert np.all(np.abs(hips[:, 0] - 0.6) < 0.1)  # the simulated performer stands 0.6 m out
    assert np.all(np.diff([f.seq for f in frames]) == 1)


class StubInlet:
    """An inlet whose sender's clock runs ``offset_s`` behind this host's, with one chunk waiting."""

    def __init__(self, offset_s: float, stamps: np.ndarray) -> None:
        self.offset_s = offset_s
        self.stamps = stamps

    def time_correction(self, timeout: float) -> float:
        return self.offset_s

    def pull_chunk(self, **_: Any) -> tuple[np.ndarray, np.ndarray]:
        stamps, self.stamps = self.stamps, np.zeros(0)
        return np.ones((len(stamps), 3), dtype=np.float32), stamps

    def close_stream(self) -> None:
        return None


def test_the_link_applies_lsls_clock_offset_to_a_senders_timestamps() -> None:
    # Another host's clock: 1000 s behind this one; its samples were taken 0.25 s and 0.2 s ago.
    link = LslLink("lsl://name=remote")
    now = pylsl.local_clock()
    link._inlet = StubInlet(1000.0, np.array([now - 1000.25, now - 1000.2]))
    before = pylsl.local_clock()
    packet = link.read(0.0)
    after = pylsl.local_clock()
    ((first, second),) = PacketDecoder().feed(packet)
    assert isinstance(first, lp.SampleRecord) and isinstance(second, lp.SampleRecord)
    assert before - now + 0.25 - 1e-6 <= first.age_ns / 1e9 <= after - now + 0.25 + 1e-6
    assert (first.age_ns - second.age_ns) / 1e9 == pytest.approx(0.05, abs=1e-6)

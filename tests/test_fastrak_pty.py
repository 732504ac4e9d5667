"""The FASTRAK driver through real pyserial on a real pseudo-terminal served by the simulator."""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from capd import quat
from capd.clock import MonotonicClock
from capd.drivers.fastrak.driver import FAMILY, FastrakDriver, FastrakOptions
from capd.drivers.lifecycle import Backoff, DeviceRunner, DeviceState
from capd.drivers.links import SerialSettings
from capd.drivers.links.serial import SerialLink
from capd.frame import Sample
from capd.simulators.fastrak import FastrakModel
from capd.simulators.pty import PtyServer

pytestmark = pytest.mark.pty
WAIT_S = 10.0


class ServedUnit:
    """A simulated FASTRAK on a pty, served by a test thread until the test ends."""

    def __init__(self, link_path: Path, baud: int = 115200) -> None:
        self.clock = MonotonicClock()
        self.model = FastrakModel(stations=4, baud=baud)
        self.model.set_origin(self.clock.now_ns())
        self.server = PtyServer(self.model, self.clock, link_path)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.server.serve, args=(self.stop,), name="test-sim")
        self.thread.start()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.server.close()


@pytest.fixture
def unit(tmp_path: Path) -> Iterator[ServedUnit]:
    served = ServedUnit(tmp_path / "fastrak0")
    yield served
    served.close()


def runner_for(path: str, baud: int = 115200) -> DeviceRunner:
    clock = MonotonicClock()
    link = SerialLink(path, SerialSettings(baud=baud))
    return DeviceRunner(FastrakDriver("fastrak", FastrakOptions(), clock), link, clock, Backoff(0.05, 0.2))


def state_now(runner: DeviceRunner) -> DeviceState:
    """The runner's state, read again (a step may have changed it)."""
    return runner.state


def read_samples(runner: DeviceRunner, count: int, timeout_s: float = WAIT_S) -> list[Sample]:
    clock = MonotonicClock()
    deadline = clock.now_ns() + timeout_s * 1e9
    samples: list[Sample] = []
    while len(samples) < count and clock.now_ns() < deadline:
        samples += [s for s in runner.step() if isinstance(s, Sample)]
    assert len(samples) >= count, f"{len(samples)} samples in {timeout_s} s; status {runner.status}"
    return samples


def test_decoded_poses_equal_the_simulators_true_poses(unit: ServedUnit) -> None:
    runner = runner_for(str(unit.server.link_path))
    try:
        samples = read_samples(runner, 120)
    finally:
        runner.close()
    sent = list(unit.model.sent)
    assert len(sent) >= len(samples)
    for sample, (station, sampled_at) in zip(samples, sent, strict=False):
        truth = unit.model.pose_at(station, sampled_at)
        assert sample.channel == station
        assert math.dist(sample.position, truth.position) < 1e-6
        assert sample.orientation is not None
        assert quat.angle_between_degrees(sample.orientation, truth.orientation) < 1e-3
    assert runner.status.garbage_bytes == 0


def test_the_link_dropped_and_brought_back_resumes_by_itself(unit: ServedUnit) -> None:
    runner = runner_for(str(unit.server.link_path))
    try:
        read_samples(runner, 20)
        unit.server.hang_up()
        clock = MonotonicClock()
        deadline = clock.now_ns() + WAIT_S * 1e9
        while runner.state is not DeviceState.BACKOFF and clock.now_ns() < deadline:
            runner.step()
        assert runner.state is DeviceState.BACKOFF
        unit.server.open()
        read_samples(runner, 20)
        assert state_now(runner) is DeviceState.STREAMING
        assert runner.status.reopens >= 1
    finally:
        runner.close()


def test_a_driver_at_the_wrong_baud_rate_says_so(unit: ServedUnit) -> None:
    runner = runner_for(str(unit.server.link_path), baud=9600)
    clock = MonotonicClock()
    deadline = clock.now_ns() + WAIT_S * 1e9
    try:
        while runner.status.last_error is None and clock.now_ns() < deadline:
            runner.step()
    finally:
        runner.close()
    assert runner.status.last_error is not None
    assert "at 9600 baud" in runner.status.last_error
    assert runner.status.last_error.endswith("rate?")
    assert FAMILY.serial_defaults.baud == unit.model.baud

"""The FASTRAK driver through real pyserial on a real pseudo-terminal served by the simulator."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import pytest

from capd import quat
from capd.clock import MonotonicClock
from capd.drivers.fastrak import protocol as ft
from capd.drivers.fastrak.driver import FastrakDriver, FastrakOptions
from capd.drivers.lifecycle import DeviceRunner, DeviceState
from capd.simulators.fastrak import FastrakModel
from tests.units import WAIT_S, ServedUnit, pty_runner, read_and_close, read_samples, state_now, step_until_error

pytestmark = pytest.mark.pty


class ServedFastrak(ServedUnit):
    model: FastrakModel


@pytest.fixture
def unit(tmp_path: Path) -> Iterator[ServedFastrak]:
    model = FastrakModel(stations=4, baud=115200)
    model.set_origin(MonotonicClock().now_ns())
    served = ServedFastrak(model, tmp_path / "fastrak0")
    yield served
    served.close()


def runner_for(path: str, baud: int = 115200) -> DeviceRunner:
    return pty_runner(FastrakDriver("fastrak", FastrakOptions(), MonotonicClock()), path, baud)


def test_decoded_poses_equal_the_simulators_true_poses(unit: ServedFastrak) -> None:
    runner = runner_for(unit.path)
    samples = read_and_close(runner, 120)
    sent = list(unit.model.sent)
    assert len(sent) >= len(samples)
    for sample, (station, sampled_at) in zip(samples, sent, strict=False):
        truth = unit.model.pose_at(station, sampled_at)
        assert sample.channel == station
        assert math.dist(sample.position, truth.position) < 1e-6
        assert sample.orientation is not None
        assert quat.angle_between_degrees(sample.orientation, truth.orientation) < 1e-3
    assert runner.status.garbage_bytes == 0


def test_the_link_dropped_and_brought_back_resumes_by_itself(unit: ServedFastrak) -> None:
    runner = runner_for(unit.path)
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


def test_a_driver_at_the_wrong_baud_rate_says_so(unit: ServedFastrak) -> None:
    runner = runner_for(unit.path, baud=9600)
    step_until_error(runner)
    assert runner.status.last_error is not None
    assert "at 9600 baud" in runner.status.last_error
    assert runner.status.last_error.endswith("rate?")
    assert ft.SERIAL_DEFAULTS.baud == unit.model.baud

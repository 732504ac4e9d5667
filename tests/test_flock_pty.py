"""The Flock of Birds driver through real pyserial on a pseudo-terminal served by the simulator."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import pytest

from capd.clock import MonotonicClock
from capd.drivers.flock.driver import FAMILY, FlockDriver, FlockOptions
from capd.drivers.lifecycle import Backoff, DeviceRunner, DeviceState
from capd.drivers.links import SerialSettings
from capd.drivers.links.serial import SerialLink
from capd.simulators.flock import FlockModel
from tests.units import ServedUnit, error_to_truth, read_samples

pytestmark = pytest.mark.pty
WAIT_S = 10.0


class ServedFlock(ServedUnit):
    model: FlockModel


POSITION_TOLERANCE_M = 4 * 36 / 32768 * 0.0254 * math.sqrt(3)


@pytest.fixture(params=[1, 3], ids=["standalone", "three-birds"])
def flock(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[ServedFlock]:
    served = ServedFlock(FlockModel(birds=request.param), tmp_path / "flock0")
    yield served
    served.close()


def runner_for(flock: ServedFlock, baud: int = 115200) -> DeviceRunner:
    clock = MonotonicClock()
    driver = FlockDriver("fob", FlockOptions(birds=flock.model.birds), clock)
    link = SerialLink(str(flock.server.link_path), SerialSettings(baud=baud))
    return DeviceRunner(driver, link, clock, Backoff(0.05, 0.2))


def test_decoded_poses_equal_the_simulators_true_poses(flock: ServedFlock) -> None:
    runner = runner_for(flock)
    try:
        samples = read_samples(runner, 150)
    finally:
        runner.close()
    sent = list(flock.model.sent)
    for sample in samples:
        position_error, angle_error = error_to_truth(sample, sent, flock.model.pose_at)
        assert position_error <= POSITION_TOLERANCE_M
        assert angle_error <= 0.08
    assert {s.channel for s in samples} == set(range(1, flock.model.birds + 1))
    assert runner.status.garbage_bytes == 0
    assert runner.state is DeviceState.STREAMING


def test_a_driver_at_the_wrong_baud_rate_says_so_within_seconds(flock: ServedFlock) -> None:
    right = runner_for(flock)
    try:
        read_samples(right, 10)  # leaves the flock streaming, as a crashed program would
    finally:
        right.close()
    wrong = runner_for(flock, baud=9600)
    clock = MonotonicClock()
    started = clock.now_ns()
    try:
        while wrong.status.last_error is None and clock.now_ns() < started + WAIT_S * 1e9:
            wrong.step()
    finally:
        wrong.close()
    message = wrong.status.last_error or ""
    assert (clock.now_ns() - started) / 1e9 < 4.0
    assert message == (
        f"no valid Flock of Birds record on {flock.server.link_path} at 9600 baud in 1 s; "
        "is the unit set to another rate?"
    )
    assert FAMILY.serial_defaults.baud == flock.model.baud

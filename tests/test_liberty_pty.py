"""The Liberty and Patriot drivers through real pyserial on a pseudo-terminal served by the simulator."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import pytest

from capd import quat
from capd.clock import MonotonicClock
from capd.drivers.liberty import protocol as lp
from capd.drivers.liberty.driver import LibertyDriver, LibertyOptions, PatriotDriver, PatriotOptions
from capd.drivers.lifecycle import DeviceRunner, DeviceState, Driver
from capd.simulators.liberty import LibertyModel
from tests.units import ServedUnit, pty_runner, read_and_close, step_until_error

pytestmark = pytest.mark.pty


class ServedLiberty(ServedUnit):
    model: LibertyModel


@pytest.fixture(params=["liberty", "patriot"])
def unit(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[ServedLiberty]:
    served = ServedLiberty(LibertyModel(request.param, sensors=2), tmp_path / request.param)
    yield served
    served.close()


def runner_for(unit: ServedLiberty, baud: int = 115200) -> DeviceRunner:
    clock = MonotonicClock()
    driver: Driver
    if unit.model.family == "patriot":
        driver = PatriotDriver("pat", PatriotOptions(), clock)
    else:
        driver = LibertyDriver("lib", LibertyOptions(sensors=[1, 2]), clock)
    return pty_runner(driver, unit.path, baud)


def test_decoded_poses_equal_the_simulators_true_poses(unit: ServedLiberty) -> None:
    runner = runner_for(unit)
    samples = read_and_close(runner, 120)
    for sample in samples:
        assert sample.device_seq is not None
        truth = unit.model.pose_at(sample.channel, unit.model.cycle_start_ns(sample.device_seq))
        assert math.dist(sample.position, truth.position) < 1e-6
        assert sample.orientation is not None
        assert quat.angle_between_degrees(sample.orientation, truth.orientation) < 2e-3
    assert {s.channel for s in samples} == {1, 2}
    assert runner.status.garbage_bytes == 0
    assert runner.state is DeviceState.STREAMING


def test_a_driver_at_the_wrong_baud_rate_says_so_within_seconds(unit: ServedLiberty) -> None:
    read_and_close(runner_for(unit), 10)  # leaves the unit streaming, as a crashed program would
    wrong = runner_for(unit, baud=9600)
    elapsed_s = step_until_error(wrong)
    message = wrong.status.last_error or ""
    assert elapsed_s < 4.0
    assert f"no valid {wrong.driver.display_name} record on {unit.server.link_path} at 9600 baud" in message
    assert "is the unit set to another rate?" in message
    assert lp.SERIAL_DEFAULTS.baud == unit.model.baud

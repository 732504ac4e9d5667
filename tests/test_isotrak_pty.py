"""The Isotrak II driver through real pyserial on a pseudo-terminal served by the simulator."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import pytest

from capd.clock import MonotonicClock
from capd.drivers.isotrak import protocol as ip
from capd.drivers.isotrak.driver import IsotrakDriver, IsotrakOptions
from capd.drivers.lifecycle import DeviceRunner, DeviceState
from capd.simulators.isotrak import IsotrakModel
from tests.units import ServedUnit, error_to_truth, pty_runner, read_and_close, step_until_error

pytestmark = pytest.mark.pty


class ServedIsotrak(ServedUnit):
    model: IsotrakModel


@pytest.fixture
def unit(tmp_path: Path) -> Iterator[ServedIsotrak]:
    served = ServedIsotrak(IsotrakModel(stations=2), tmp_path / "isotrak0")
    yield served
    served.close()


def runner_for(unit: ServedIsotrak, baud: int = ip.SERIAL_DEFAULTS.baud) -> DeviceRunner:
    return pty_runner(IsotrakDriver("iso", IsotrakOptions(), MonotonicClock()), unit.path, baud)


def test_decoded_poses_equal_the_simulators_true_poses(unit: ServedIsotrak) -> None:
    model = unit.model
    runner = runner_for(unit)
    samples = read_and_close(runner, 60)
    sent = list(model.sent)
    for sample in samples:
        position_error, angle_error = error_to_truth(sample, sent, model.pose_at)
        assert position_error <= ip.METRES_PER_COUNT * math.sqrt(3)
        assert angle_error <= 0.02
    assert {s.channel for s in samples} == {1, 2}
    assert runner.status.garbage_bytes == 0
    assert runner.state is DeviceState.STREAMING


def test_a_driver_at_the_wrong_baud_rate_says_so_within_seconds(unit: ServedIsotrak) -> None:
    read_and_close(runner_for(unit), 10)  # leaves the unit streaming, as a crashed program would
    wrong = runner_for(unit, baud=115200)
    elapsed_s = step_until_error(wrong)
    message = wrong.status.last_error or ""
    assert elapsed_s < 4.0
    assert f"no valid Polhemus Isotrak II record on {unit.server.link_path} at 115200 baud" in message
    assert "is the unit set to another rate?" in message

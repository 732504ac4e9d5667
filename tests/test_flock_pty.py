"""The Flock of Birds driver through real pyserial on a pseudo-terminal served by the simulator."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import pytest

from capd.clock import MonotonicClock
from capd.drivers.flock import protocol as fp
from capd.drivers.flock.driver import FlockDriver, FlockOptions
from capd.drivers.lifecycle import DeviceRunner, DeviceState
from capd.simulators.flock import FlockModel
from tests.units import ServedUnit, error_to_truth, pty_runner, read_and_close, step_until_error

pytestmark = pytest.mark.pty


class ServedFlock(ServedUnit):
    model: FlockModel


POSITION_TOLERANCE_M = 4 * 36 / 32768 * 0.0254 * math.sqrt(3)


@pytest.fixture(params=[1, 3], ids=["standalone", "three-birds"])
def flock(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[ServedFlock]:
    served = ServedFlock(FlockModel(birds=request.param), tmp_path / "flock0")
    yield served
    served.close()


def runner_for(flock: ServedFlock, baud: int = 115200) -> DeviceRunner:
    return pty_runner(FlockDriver("fob", FlockOptions(birds=flock.model.birds), MonotonicClock()), flock.path, baud)


def test_decoded_poses_equal_the_simulators_true_poses(flock: ServedFlock) -> None:
    runner = runner_for(flock)
    samples = read_and_close(runner, 150)
    sent = list(flock.model.sent)
    for sample in samples:
        position_error, angle_error = error_to_truth(sample, sent, flock.model.pose_at)
        assert position_error <= POSITION_TOLERANCE_M
        assert angle_error <= 0.08
    assert {s.channel for s in samples} == set(range(1, flock.model.birds + 1))
    assert runner.status.garbage_bytes == 0
    assert runner.state is DeviceState.STREAMING


def test_a_driver_at_the_wrong_baud_rate_says_so_within_seconds(flock: ServedFlock) -> None:
    read_and_close(runner_for(flock), 10)  # leaves the flock streaming, as a crashed program would
    wrong = runner_for(flock, baud=9600)
    elapsed_s = step_until_error(wrong)
    message = wrong.status.last_error or ""
    assert elapsed_s < 4.0
    assert message == (
        f"no valid Flock of Birds record on {flock.server.link_path} at 9600 baud in 1 s; "
        "is the unit set to another rate?"
    )
    assert fp.SERIAL_DEFAULTS.baud == flock.model.baud

"""The Isotrak II driver through real pyserial on a pseudo-terminal served by the simulator."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import pytest

from capd.clock import MonotonicClock
from capd.drivers.isotrak import protocol as ip
from capd.drivers.isotrak.driver import FAMILY, IsotrakDriver, IsotrakOptions
from capd.drivers.lifecycle import Backoff, DeviceRunner, DeviceState
from capd.drivers.links import SerialSettings
from capd.drivers.links.serial import SerialLink
from capd.simulators.isotrak import IsotrakModel
from capd.simulators.pty import PtyServer
from tests.units import ServedUnit, error_to_truth, read_samples

pytestmark = pytest.mark.pty
WAIT_S = 10.0


@pytest.fixture
def unit(tmp_path: Path) -> Iterator[tuple[IsotrakModel, PtyServer]]:
    model = IsotrakModel(stations=2)
    served = ServedUnit(model, tmp_path / "isotrak0")
    yield model, served.server
    served.close()


def runner_for(server: PtyServer, baud: int = FAMILY.serial_defaults.baud) -> DeviceRunner:
    clock = MonotonicClock()
    link = SerialLink(str(server.link_path), SerialSettings(baud=baud))
    return DeviceRunner(IsotrakDriver("iso", IsotrakOptions(), clock), link, clock, Backoff(0.05, 0.2))


def test_decoded_poses_equal_the_simulators_true_poses(unit: tuple[IsotrakModel, PtyServer]) -> None:
    model, server = unit
    runner = runner_for(server)
    try:
        samples = read_samples(runner, 60)
    finally:
        runner.close()
    sent = list(model.sent)
    for sample in samples:
        position_error, angle_error = error_to_truth(sample, sent, model.pose_at)
        assert position_error <= ip.METRES_PER_COUNT * math.sqrt(3)
        assert angle_error <= 0.02
    assert {s.channel for s in samples} == {1, 2}
    assert runner.status.garbage_bytes == 0
    assert runner.state is DeviceState.STREAMING


def test_a_driver_at_the_wrong_baud_rate_says_so_within_seconds(unit: tuple[IsotrakModel, PtyServer]) -> None:
    _, server = unit
    right = runner_for(server)
    try:
        read_samples(right, 10)  # leaves the unit streaming, as a crashed program would
    finally:
        right.close()
    wrong = runner_for(server, baud=115200)
    clock = MonotonicClock()
    started = clock.now_ns()
    try:
        while wrong.status.last_error is None and clock.now_ns() < started + WAIT_S * 1e9:
            wrong.step()
    finally:
        wrong.close()
    message = wrong.status.last_error or ""
    assert (clock.now_ns() - started) / 1e9 < 4.0
    assert f"no valid Polhemus Isotrak II record on {server.link_path} at 115200 baud" in message
    assert "is the unit set to another rate?" in message

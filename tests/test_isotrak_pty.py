"""The Isotrak II driver through real pyserial on a pseudo-terminal served by the simulator."""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from capd import quat
from capd.clock import MonotonicClock
from capd.drivers.isotrak import protocol as ip
from capd.drivers.isotrak.driver import FAMILY, IsotrakDriver, IsotrakOptions
from capd.drivers.lifecycle import Backoff, DeviceRunner, DeviceState
from capd.drivers.links import SerialSettings
from capd.drivers.links.serial import SerialLink
from capd.frame import Sample
from capd.simulators.isotrak import IsotrakModel
from capd.simulators.pty import PtyServer

pytestmark = pytest.mark.pty
WAIT_S = 10.0


@pytest.fixture
def unit(tmp_path: Path) -> Iterator[tuple[IsotrakModel, PtyServer]]:
    clock = MonotonicClock()
    model = IsotrakModel(stations=2)
    model.set_origin(clock.now_ns())
    server = PtyServer(model, clock, tmp_path / "isotrak0")
    stop = threading.Event()
    thread = threading.Thread(target=server.serve, args=(stop,), name="test-sim")
    thread.start()
    yield model, server
    stop.set()
    thread.join(5)
    server.close()


def runner_for(server: PtyServer, baud: int = FAMILY.serial_defaults.baud) -> DeviceRunner:
    clock = MonotonicClock()
    link = SerialLink(str(server.link_path), SerialSettings(baud=baud))
    return DeviceRunner(IsotrakDriver("iso", IsotrakOptions(), clock), link, clock, Backoff(0.05, 0.2))


def read_samples(runner: DeviceRunner, count: int) -> list[Sample]:
    clock = MonotonicClock()
    deadline = clock.now_ns() + WAIT_S * 1e9
    samples: list[Sample] = []
    while len(samples) < count and clock.now_ns() < deadline:
        samples += [s for s in runner.step() if isinstance(s, Sample)]
    assert len(samples) >= count, f"{len(samples)} samples in {WAIT_S} s; status {runner.status}"
    return samples


def test_decoded_poses_equal_the_simulators_true_poses(unit: tuple[IsotrakModel, PtyServer]) -> None:
    model, server = unit
    runner = runner_for(server)
    try:
        samples = read_samples(runner, 60)
    finally:
        runner.close()
    sent = list(model.sent)
    for sample in samples:
        # Every pose sent for this sensor in the second before the sample arrived: the reader can
        # lag the unit by a few records on a loaded machine.
        window = (sample.t_host_ns - 1_000_000_000, sample.t_host_ns)
        candidates = [t for station, t in sent if station == sample.channel and window[0] <= t <= window[1]]
        errors = []
        for sampled in candidates:
            truth = model.pose_at(sample.channel, sampled)
            assert sample.orientation is not None
            errors.append(
                (
                    math.dist(sample.position, truth.position),
                    quat.angle_between_degrees(sample.orientation, truth.orientation),
                )
            )
        position_error, angle_error = min(errors)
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

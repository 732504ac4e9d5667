"""The FASTRAK driver through real pyserial on a real pseudo-terminal served by the simulator: the line
hung up and brought back (what every family does on a pty is the conformance suite's)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from capd.clock import MonotonicClock
from capd.drivers.fastrak.driver import FastrakDriver, FastrakOptions
from capd.drivers.lifecycle import DeviceRunner, DeviceState
from capd.simulators.fastrak import FastrakModel
from tests.units import WAIT_S, ServedUnit, pty_runner, read_samples, state_now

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

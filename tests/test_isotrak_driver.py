"""The Isotrak II driver paired with its simulator in memory on a fake clock."""

from __future__ import annotations

import math

import pytest

from capd.clock import FakeClock
from capd.drivers import family
from capd.drivers.isotrak import protocol as ip
from capd.drivers.isotrak.driver import FAMILY, IsotrakDriver, IsotrakOptions
from capd.drivers.lifecycle import DeviceRunner, DeviceState
from capd.options import parse_options
from capd.simulators.isotrak import IsotrakModel
from capd.simulators.memory import ModelLink
from tests.units import collect, error_to_truth, paired_in_memory

# One count per axis, and a count per quaternion component, at most.
POSITION_TOLERANCE_M = ip.METRES_PER_COUNT * math.sqrt(3)
ANGLE_TOLERANCE_DEG = 0.02


def paired(options: IsotrakOptions | None = None, **model_args: int) -> tuple[DeviceRunner, IsotrakModel, ModelLink]:
    model = IsotrakModel(**model_args)  # type: ignore[arg-type]
    runner, link = paired_in_memory(model, lambda clock: IsotrakDriver("iso", options or IsotrakOptions(), clock))
    return runner, model, link


def test_binary_records_decode_to_the_true_poses_within_one_count() -> None:
    runner, model, _ = paired()
    samples = collect(runner, 120)
    assert runner.state is DeviceState.STREAMING
    for sample in samples:
        position_error, angle_error = error_to_truth(sample, model.sent, model.pose_at)
        assert position_error <= POSITION_TOLERANCE_M
        assert angle_error <= ANGLE_TOLERANCE_DEG
    assert runner.status.model == "Isotrak II 2.0"
    assert runner.status.garbage_bytes == 0
    assert {s.channel for s in samples} == {1, 2}


def test_the_two_stations_share_the_systems_rate_as_far_as_9600_baud_carries() -> None:
    runner, model, _ = paired()
    samples = collect(runner, 240)
    span_s = (samples[-1].t_host_ns - samples[0].t_host_ns) / 1e9
    carried = 9600 / 10 / ip.WIRE_LENGTH  # 48 records/s, less than the system's 60
    assert (len(samples) - 1) / span_s == pytest.approx(carried, rel=0.02)
    assert model.cycles_dropped > 0
    runner, model, _ = paired(baud=115200)
    fast = collect(runner, 240)
    span_s = (fast[-1].t_host_ns - fast[0].t_host_ns) / 1e9
    assert (len(fast) - 1) / span_s == pytest.approx(60.0, rel=0.02)
    assert model.cycles_dropped == 0


def test_polled_mode_and_duplicates() -> None:
    runner, model, link = paired(IsotrakOptions(mode="polled", poll_hz=20.0))
    samples = collect(runner, 30)
    assert not model.continuous
    assert link.written.count(b"P") >= 10
    assert {s.channel for s in samples} == {1, 2}
    still = IsotrakModel()
    still.set_origin(0)
    first = still.record_for(1, 10**9)
    assert still.record_for(1, 10**9) == first  # same pose, same record: what a duplicate looks like
    driver = IsotrakDriver("iso", IsotrakOptions(), FakeClock())
    status = runner.status
    before = status.duplicates
    driver.decode(ip.encode_pose(first) * 3, 0, status)
    assert status.duplicates == before + 2


def test_a_wrong_hemisphere_mirrors_positions() -> None:
    runner, model, _ = paired(IsotrakOptions(stations=[1], hemisphere=[-1.0, 0.0, 0.0]), stations=1)
    for sample in collect(runner, 20):
        assert error_to_truth(sample, model.sent, model.pose_at, mirrored=True)[0] <= POSITION_TOLERANCE_M


def test_options_and_registry() -> None:
    options, problems = parse_options(IsotrakOptions, {"stations": [1, 3]}, "device.iso")
    assert options is None
    assert "stations must be 1-2" in problems[0].what
    assert family("isotrak") is FAMILY
    assert ip.SERIAL_DEFAULTS.baud == IsotrakModel().baud

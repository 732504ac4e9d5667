"""The FASTRAK driver and simulator paired in memory with a fake clock: values, lifecycle, faults."""

from __future__ import annotations

import math

import pytest

from capd import quat
from capd.drivers.fastrak.driver import FastrakDriver, FastrakOptions
from capd.drivers.lifecycle import DeviceRunner, DeviceState
from capd.frame import Sample
from capd.simulators.fastrak import FastrakModel
from capd.simulators.memory import ModelLink
from tests.units import collect, paired_in_memory

INCH = 0.0254


def paired(options: FastrakOptions | None = None, stations: int = 4) -> tuple[DeviceRunner, FastrakModel, ModelLink]:
    model = FastrakModel(stations=stations)
    runner, link = paired_in_memory(
        model, lambda clock: FastrakDriver("fastrak", options or FastrakOptions(), clock), max_backoff_s=2.0
    )
    return runner, model, link


def assert_matches_truth(
    samples: list[Sample], model: FastrakModel, position_tol_m: float, angle_tol_deg: float
) -> None:
    sent = list(model.sent)
    assert len(sent) >= len(samples)
    for sample, (station, sampled_at) in zip(samples, sent, strict=False):
        truth = model.pose_at(station, sampled_at)
        assert sample.channel == station
        assert math.dist(sample.position, truth.position) <= position_tol_m
        assert sample.orientation is not None
        assert quat.angle_between_degrees(sample.orientation, truth.orientation) <= angle_tol_deg


def test_binary_records_decode_to_the_true_poses_within_float32() -> None:
    runner, model, _ = paired()
    samples = collect(runner, 240)
    assert runner.state is DeviceState.STREAMING
    assert [s.channel for s in samples[:8]] == [1, 2, 3, 4, 1, 2, 3, 4]
    assert_matches_truth(samples, model, position_tol_m=1e-6, angle_tol_deg=1e-3)
    assert runner.status.model == "capd FASTRAK simulator"
    assert runner.status.garbage_bytes == 0


def test_ascii_inches_decode_within_the_formats_resolution() -> None:
    runner, model, _ = paired(FastrakOptions(record_format="ascii", units="inches"))
    samples = collect(runner, 120)
    # 0.01 in per axis and four decimals per quaternion component.
    assert_matches_truth(samples, model, position_tol_m=0.005 * INCH * math.sqrt(3) + 1e-9, angle_tol_deg=0.02)


def test_rate_is_120_records_per_second_shared_across_stations() -> None:
    runner, _, _ = paired()
    samples = collect(runner, 600)
    span_s = (samples[-1].t_host_ns - samples[0].t_host_ns) / 1e9
    assert len(samples[1:]) / span_s == pytest.approx(120.0, rel=0.01)


def test_polled_mode_sends_p_and_gets_every_station() -> None:
    runner, model, link = paired(FastrakOptions(mode="polled", poll_hz=30.0))
    samples = collect(runner, 40)
    assert not model.continuous
    assert link.written.count(b"P") >= 10
    assert {s.channel for s in samples} == {1, 2, 3, 4}


def test_a_silent_unit_is_retried_with_backoff_and_reported() -> None:
    runner, model, link = paired()
    model.receive = lambda data, now_ns: None  # type: ignore[method-assign]
    for _ in range(400):
        runner.step()
    status = runner.status
    assert status.state in (DeviceState.BACKOFF, DeviceState.CONNECTING, DeviceState.CONFIGURING)
    assert status.last_error is not None
    assert "no answer from fastrak on memory" in status.last_error
    assert status.reopens >= 2
    assert link.opens == status.reopens + 1


def test_a_unit_that_stops_mid_stream_is_waited_for_then_configured_again_on_the_same_link() -> None:
    runner, model, link = paired()
    collect(runner, 20)
    model.continuous = False  # the unit stops talking (power glitch, someone pressed a key)
    states = set()
    for _ in range(200):
        runner.step()
        states.add(runner.state)
    assert DeviceState.RESYNCING in states
    assert runner.state is DeviceState.STREAMING  # configured again, the unit streams again
    assert runner.status.reopens == 0 and link.opens == 1  # the link was never closed
    assert "no answer from fastrak on memory in 4.5 s" in (runner.status.last_error or "")

"""The Liberty and Patriot drivers paired with their simulator in memory on a fake clock."""

from __future__ import annotations

import math

import pytest

from capd import quat
from capd.clock import FakeClock
from capd.drivers import family
from capd.drivers.liberty import protocol as lp
from capd.drivers.liberty.driver import (
    LIBERTY,
    PATRIOT,
    LibertyDriver,
    LibertyOptions,
    PatriotDriver,
    PatriotOptions,
)
from capd.drivers.lifecycle import DeviceRunner, DeviceState
from capd.frame import Sample
from capd.options import parse_options
from capd.simulators.liberty import USB_BAUD_EQUIVALENT, LibertyModel
from capd.simulators.memory import ModelLink
from tests.units import collect, paired_in_memory


def paired(
    options: LibertyOptions | None = None, *, family_name: str = "liberty", sensors: int = 4, baud: int = 115200
) -> tuple[DeviceRunner, LibertyModel, ModelLink]:
    model = LibertyModel(family_name, sensors=sensors, baud=baud)

    def driver(clock: FakeClock) -> LibertyDriver:
        if family_name == "patriot":
            return PatriotDriver("pat", options or PatriotOptions(), clock)
        return LibertyDriver("lib", options or LibertyOptions(sensors=list(range(1, sensors + 1))), clock)

    runner, link = paired_in_memory(model, driver)
    return runner, model, link


def truth_for(model: LibertyModel, sample: Sample) -> tuple[tuple[float, float, float], quat.Quaternion]:
    """The pose the unit sampled for ``sample``, found from its frame counter."""
    assert sample.device_seq is not None
    pose = model.pose_at(sample.channel, model.cycle_start_ns(sample.device_seq))
    return pose.position, pose.orientation


@pytest.mark.parametrize("orientation", ["quaternion", "euler"])
def test_frames_decode_to_the_true_poses_within_float32(orientation: str) -> None:
    runner, model, _ = paired(LibertyOptions(orientation=orientation), baud=USB_BAUD_EQUIVALENT)  # type: ignore[arg-type]
    samples = collect(runner, 400)
    assert runner.state is DeviceState.STREAMING
    for sample in samples:
        position, rotation = truth_for(model, sample)
        assert math.dist(sample.position, position) < 1e-6
        assert sample.orientation is not None
        assert quat.angle_between_degrees(sample.orientation, rotation) < 2e-3
        assert sample.t_device_ns is not None
    assert runner.status.model is not None and runner.status.model.startswith("Liberty")
    assert runner.status.garbage_bytes == 0
    assert runner.status.duplicates == 0


def test_inches_are_converted_too() -> None:
    runner, model, _ = paired(LibertyOptions(units="inches", sensors=[1, 2]), sensors=2, baud=USB_BAUD_EQUIVALENT)
    for sample in collect(runner, 50):
        assert math.dist(sample.position, truth_for(model, sample)[0]) < 2e-6
    assert not model.metric


def test_liberty_samples_every_sensor_at_240_hz_when_the_line_carries_it() -> None:
    runner, model, _ = paired(baud=USB_BAUD_EQUIVALENT)
    samples = collect(runner, 4 * 480)
    sensor_1 = [s for s in samples if s.channel == 1]
    span_s = (sensor_1[-1].t_host_ns - sensor_1[0].t_host_ns) / 1e9
    assert (len(sensor_1) - 1) / span_s == pytest.approx(240.0, rel=0.01)
    assert [s.device_seq for s in sensor_1[1:5]] == [sensor_1[0].device_seq + i for i in range(1, 5)]  # type: ignore[operator]
    assert model.cycles_dropped == 0


def test_a_slow_line_drops_whole_cycles_and_the_driver_counts_the_gap() -> None:
    runner, model, _ = paired(baud=115200)  # 4 sensors x 45 bytes x 240 Hz do not fit in 11.5 kB/s
    samples = collect(runner, 400)
    assert model.cycles_dropped > 0
    skipped = runner.status.extra["frames_skipped"]
    assert skipped > 0
    rate = (len([s for s in samples if s.channel == 1]) - 1) / ((samples[-1].t_host_ns - samples[0].t_host_ns) / 1e9)
    assert rate < 115200 / 10 / (4 * 45) + 1


def test_patriot_streams_60_hz_per_sensor_with_its_own_preamble() -> None:
    runner, model, _ = paired(family_name="patriot", sensors=2)
    samples = collect(runner, 240)
    sensor_2 = [s for s in samples if s.channel == 2]
    span_s = (sensor_2[-1].t_host_ns - sensor_2[0].t_host_ns) / 1e9
    assert (len(sensor_2) - 1) / span_s == pytest.approx(60.0, rel=0.02)
    assert runner.status.model is not None and runner.status.model.startswith("Patriot")
    for sample in samples:
        assert math.dist(sample.position, truth_for(model, sample)[0]) < 1e-6


def test_polling_faster_than_the_unit_samples_counts_duplicates() -> None:
    runner, _, _ = paired(PatriotOptions(mode="polled", poll_hz=240.0), family_name="patriot", sensors=2)
    samples = collect(runner, 200)
    assert runner.status.duplicates > 0.5 * len(samples)
    sequences = [s.device_seq for s in samples if s.channel == 1]
    assert len(set(sequences)) < len(sequences)


def test_the_hemisphere_option_is_sent_and_a_wrong_one_mirrors_positions() -> None:
    runner, model, _ = paired(LibertyOptions(sensors=[1], hemisphere=[-1.0, 0.0, 0.0]), sensors=1)
    for sample in collect(runner, 20):
        position, _ = truth_for(model, sample)
        assert math.dist(sample.position, tuple(-v for v in position)) < 1e-6
    assert model.hemispheres[1] == (-1.0, 0.0, 0.0)


def test_a_refused_init_command_fails_configuration_with_the_units_words() -> None:
    runner, _, _ = paired(LibertyOptions(sensors=[1], init=["Z9"]), sensors=1)
    for _ in range(50):
        runner.step()
    assert runner.state is not DeviceState.STREAMING
    assert "refused 'Z'" in (runner.status.last_error or "")
    assert "unknown command" in (runner.status.last_error or "")


def test_sensors_the_unit_does_not_detect_are_reported() -> None:
    runner, _, _ = paired(LibertyOptions(sensors=[1, 2, 5]), sensors=2)
    samples = collect(runner, 40)
    assert runner.status.extra["sensors_missing"] == [5]
    assert {s.channel for s in samples} == {1, 2}


def test_a_patriot_refuses_a_third_station() -> None:
    model = LibertyModel("patriot", sensors=2, baud=115200)
    model.receive(b"F1\rO3,2,4,1\r", 0)
    assert b"no such station" in model.poll(10**9)


def test_options_are_checked_through_capd_options() -> None:
    options, problems = parse_options(PatriotOptions, {"sensors": [1, 3], "units": "feet"}, "device.pat")
    assert options is None
    assert {p.where for p in problems} == {"device.pat.units", "device.pat.sensors"}  # every problem at once
    assert any("sensors must be 1-2" in p.what for p in problems)
    good, problems = parse_options(LibertyOptions, {"sensors": [1, 16], "init": ["B1,0,0,0"]}, "device.lib")
    assert problems == []
    assert good is not None and good.sensors == [1, 16]


def test_families_are_registered_with_the_units_factory_settings() -> None:
    assert family("liberty") is LIBERTY
    assert family("patriot") is PATRIOT
    assert lp.SERIAL_DEFAULTS.baud == LibertyModel().baud == 115200
    assert lp.SERIAL_DEFAULTS.baud == LibertyModel("patriot", sensors=2).baud

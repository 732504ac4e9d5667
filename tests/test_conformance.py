"""The conformance suite every device family passes, generated from the registry (``capd.drivers.FAMILIES``).

A family inherits these tests by its record alone: its driver and its simulator's model (paired
in memory on a fake clock, or over a real pty through pyserial) in each of its record's
``test_setups``. Every serial family: records decode to the poses the simulator sent; garbage,
torn records, resets, unplugged sensors, silences and baud glitches are survived and counted; an
unplugged cable is followed by a stream that resumes by itself; a wrong baud rate ends in a
sentence saying so; frames flow again within a second after a 3 s dropout; the unit's model takes
any bytes. Every family: a complete record (simulator, docs row, udev rules). Tests of one
family's particulars stay in that family's own test files.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from capd.clock import Clock, FakeClock, MonotonicClock
from capd.commands.devices import udev_rules
from capd.drivers import FAMILIES, family
from capd.drivers.lifecycle import Backoff, DeviceRunner, DeviceState, Driver, Family
from capd.drivers.links.serial import SerialLink
from capd.drivers.wire import SerialSettings
from capd.frame import Reading, Sample
from capd.options import parse_options
from capd.simulators import SteppedUnit
from capd.simulators.faults import FAULT_KINDS, FaultableModel, FaultInjector, parse_faults
from capd.simulators.line import LineUnit
from capd.simulators.memory import ModelLink
from tests.units import (
    ServedUnit,
    collect,
    error_to_truth,
    pty_runner,
    read_and_close,
    read_samples,
    state_now,
    step_until_error,
)

ROOT = Path(__file__).resolve().parent.parent
FAULT_AT_S = 1.5
RUN_S = 8.0
FAMILY_RECORDS = [record for name in FAMILIES if (record := family(name)) is not None]


@dataclass(frozen=True)
class Setup:
    """One family in one of its record's test set-ups."""

    family: Family
    sim_params: Mapping[str, str]
    options: Mapping[str, Any]
    index: int

    @property
    def name(self) -> str:
        return self.family.name + (f"-{self.index}" if self.index else "")

    def model(self) -> FaultableModel:
        assert self.family.simulator is not None
        made: FaultableModel = importlib.import_module(self.family.simulator).model_from_params(self.sim_params)
        return made

    def driver(self, clock: Clock) -> Driver:
        options, problems = parse_options(self.family.options, self.options, self.name)
        assert not problems, problems
        return self.family.build(self.family.name, options, clock)

    @property
    def channels(self) -> set[int]:
        return set(self.driver(FakeClock()).channels)


SERIAL = [
    Setup(f, params, options, i)
    for f in FAMILY_RECORDS
    if f.serial_defaults is not None
    for i, (params, options) in enumerate(f.test_setups)
]


def run_with(setup: Setup, fault: str, run_s: float = RUN_S) -> tuple[DeviceRunner, FaultInjector, list[Sample]]:
    """``setup``'s driver and unit in memory on a fake clock for ``run_s`` with ``fault`` scheduled."""
    clock = FakeClock()
    model = setup.model()
    model.set_origin(clock.now_ns())
    injector = FaultInjector(model, parse_faults(fault), clock.now_ns())
    runner = DeviceRunner(setup.driver(clock), ModelLink(injector, clock), clock, Backoff(0.25, 1.0))
    end_ns = clock.now_ns() + round(run_s * 1e9)
    samples: list[Sample] = []
    for _ in range(80_000):
        if clock.now_ns() >= end_ns:
            break
        samples += [s for s in runner.step() if isinstance(s, Sample)]
    return runner, injector, samples


def after(samples: list[Sample], t_ns: int) -> set[int]:
    return {s.channel for s in samples if s.t_host_ns > t_ns}


def test_the_registry_yields_every_serial_family() -> None:
    assert {s.family.name for s in SERIAL} >= {"fastrak", "liberty", "patriot", "isotrak", "flock"}


@pytest.mark.parametrize("setup", SERIAL, ids=lambda s: s.name)
def test_records_decode_to_the_poses_the_unit_sent(setup: Setup) -> None:
    clock = FakeClock()
    model = setup.model()
    assert isinstance(model, LineUnit)
    model.set_origin(clock.now_ns())
    runner = DeviceRunner(setup.driver(clock), ModelLink(model, clock), clock)
    samples = collect(runner, 60 * len(setup.channels))
    assert runner.state is DeviceState.STREAMING
    assert {s.channel for s in samples} == setup.channels
    for sample in samples:
        position_m, angle_deg = error_to_truth(sample, model.sent, model.pose_at)
        # the coarsest record capd reads (ASCII inches, the Flock's 14 bits) is good to 0.3 mm
        assert position_m < 3e-4 and angle_deg < 0.2, (sample, position_m, angle_deg)
    assert runner.status.garbage_bytes == 0
    assert runner.status.model


@pytest.mark.parametrize("setup", SERIAL, ids=lambda s: s.name)
@pytest.mark.parametrize("fault", sorted(FAULT_KINDS))
def test_every_fault_is_survived_and_counted(setup: Setup, fault: str) -> None:
    spec = {
        "garbage": f"garbage@{FAULT_AT_S}:200",
        "torn": f"torn@{FAULT_AT_S}",
        "reset": f"reset@{FAULT_AT_S}",
        "unplug": f"unplug@{FAULT_AT_S}:1:2",
        "silent": f"silent@{FAULT_AT_S}:1.5",
        "baud": f"baud@{FAULT_AT_S}:57600:2",
    }[fault]
    runner, injector, samples = run_with(setup, spec)
    status = runner.status
    started = injector.fired[0][1]
    over = injector.fired[-1][1]
    channels = setup.channels
    assert runner.state is DeviceState.STREAMING, status
    assert after(samples, over + 500_000_000) == channels, "every sensor reports again"
    assert {s.channel for s in samples if s.t_host_ns < started} == channels
    if fault in ("garbage", "torn"):
        assert status.garbage_bytes > 0
        assert status.resyncs >= 1
        assert status.reopens == 0  # resynced in the stream, no reconnect needed
    elif fault == "unplug":
        quiet = {s.channel for s in samples if started + 100_000_000 < s.t_host_ns < over}
        assert 1 not in quiet
        if len(channels) > 1:  # the others carry on; a standalone bird unplugged is a silent unit
            assert quiet == channels - {1}
            assert status.reopens == 0
    elif fault == "reset":
        assert status.last_error is not None
    elif fault == "silent":
        assert status.resyncs >= 0 and status.reopens == 0  # waited out: no reopen, no reset
    else:
        assert status.garbage_bytes > 0


@pytest.mark.parametrize("setup", SERIAL, ids=lambda s: s.name)
def test_unplugged_and_plugged_back_the_stream_resumes_by_itself(setup: Setup) -> None:
    clock = FakeClock()
    model = setup.model()
    model.set_origin(clock.now_ns())
    link = ModelLink(model, clock)
    runner = DeviceRunner(setup.driver(clock), link, clock, Backoff(0.25, 1.0))
    collect(runner, 20)
    link.unplugged = True
    for _ in range(50):
        runner.step()
    assert runner.state is DeviceState.BACKOFF
    assert runner.status.last_error is not None
    link.unplugged = False
    collect(runner, 20)
    assert state_now(runner) is DeviceState.STREAMING
    assert runner.status.reopens >= 1


@pytest.mark.parametrize("setup", SERIAL, ids=lambda s: s.name)
def test_frames_flow_again_within_a_second_of_a_3_s_dropout_ending(setup: Setup) -> None:
    """The unit's output is lost for 3 s (a cable knocked, a glitch), then carries on: the
    driver waits the silence out and takes the stream back within 1 s of the unit speaking."""
    runner, injector, samples = run_with(setup, f"silent@{FAULT_AT_S}:3", run_s=FAULT_AT_S + 6)
    (_, silence_ns), (_, spoke_ns) = injector.fired
    resumed = {s.channel: s.t_host_ns for s in reversed(samples) if s.t_host_ns > spoke_ns}
    assert set(resumed) == setup.channels, runner.status
    first = min(resumed.values())
    assert (first - spoke_ns) / 1e9 < 1.0, f"first frame {(first - spoke_ns) / 1e9:.2f} s after the unit spoke"
    assert not [s for s in samples if silence_ns + 10_000_000 < s.t_host_ns < spoke_ns]


@pytest.mark.parametrize("setup", SERIAL, ids=lambda s: s.name)
def test_wrong_baud_for_good_ends_in_a_sentence_saying_so(setup: Setup, caplog: pytest.LogCaptureFixture) -> None:
    runner, _, _ = run_with(setup, "baud@1.5:57600")
    assert runner.state is not DeviceState.STREAMING
    assert "rate?" in (runner.status.last_error or "")
    warned = [r.getMessage() for r in caplog.records if "is the unit set to another rate?" in r.getMessage()]
    assert warned, "the garbled stream was reported as a rate problem"
    assert (runner.driver.display_name or runner.driver.family) in warned[0]


@pytest.mark.parametrize("setup", SERIAL, ids=lambda s: s.name)
@given(data=st.binary(max_size=300))
def test_the_units_model_takes_any_bytes_without_raising(setup: Setup, data: bytes) -> None:
    model = setup.model()
    model.receive(data, 1_000_000_000)
    model.poll(2_000_000_000)


def _pty_unit(setup: Setup, path: Path) -> ServedUnit:
    model = setup.model()
    model.set_origin(MonotonicClock().now_ns())
    return ServedUnit(model, path)


@pytest.mark.pty
@pytest.mark.parametrize("setup", [s for s in SERIAL if not s.index], ids=lambda s: s.name)
def test_over_a_real_pty_records_decode_to_the_poses_the_unit_sent(setup: Setup, tmp_path: Path) -> None:
    unit = _pty_unit(setup, tmp_path / setup.name)
    assert setup.family.serial_defaults is not None
    try:
        driver = setup.driver(MonotonicClock())
        runner = pty_runner(driver, unit.path, setup.family.serial_defaults.baud)
        samples = read_and_close(runner, 20 * len(setup.channels))
    finally:
        unit.close()
    model = unit.model
    assert isinstance(model, LineUnit)
    for sample in samples:
        position_m, angle_deg = error_to_truth(sample, model.sent, model.pose_at)
        assert position_m < 3e-4 and angle_deg < 0.2
    assert runner.status.garbage_bytes == 0


@pytest.mark.pty
@pytest.mark.parametrize("setup", [s for s in SERIAL if not s.index], ids=lambda s: s.name)
def test_over_a_real_pty_a_driver_at_the_wrong_baud_rate_says_so(setup: Setup, tmp_path: Path) -> None:
    unit = _pty_unit(setup, tmp_path / setup.name)
    assert setup.family.serial_defaults is not None
    wrong = 9600 if setup.family.serial_defaults.baud != 9600 else 115200
    try:
        runner = pty_runner(setup.driver(MonotonicClock()), unit.path, wrong)
        step_until_error(runner)
    finally:
        unit.close()
    assert f"at {wrong} baud" in (runner.status.last_error or "")
    assert (runner.status.last_error or "").endswith("rate?")


@pytest.mark.pty
@pytest.mark.slow
@pytest.mark.parametrize("setup", [s for s in SERIAL if not s.index], ids=lambda s: s.name)
def test_over_a_real_pty_garbage_a_torn_record_and_a_reset_are_survived(setup: Setup, tmp_path: Path) -> None:
    clock = MonotonicClock()
    model = setup.model()
    now = clock.now_ns()
    model.set_origin(now)
    injector = FaultInjector(model, parse_faults("garbage@0.8:100,torn@1.2,reset@1.6"), now)
    served = ServedUnit(injector, tmp_path / setup.name)
    runner = DeviceRunner(setup.driver(clock), SerialLink(served.path, SerialSettings(baud=model.baud)), clock)
    try:
        read_samples(runner, 20)
        while len(injector.fired) < 3 and clock.now_ns() < now + 8_000_000_000:
            runner.step()
        after_faults = read_samples(runner, 40)
    finally:
        runner.close()
        served.close()
    status = runner.status
    assert [kind for kind, _ in injector.fired] == ["garbage", "torn", "reset"]
    assert {s.channel for s in after_faults} == setup.channels
    assert status.garbage_bytes > 0
    assert status.resyncs >= 1
    assert status.last_error is not None  # the reset unit fell silent, was reported, and configured again


# --- every packet (USB, HID) family, stepped by hand on a fake clock

# USB and HID units, which their simulators serve in memory for the test to step; a network
# family (LSL) has a real stream for a simulator and its own tests (tests/test_lsl_*.py).
PACKET = [f for f in FAMILY_RECORDS if f.serial_defaults is None and f.usb_ids]


def _stepped(record: Family, clock: FakeClock) -> tuple[SteppedUnit, DeviceRunner]:
    assert record.simulator is not None
    device = importlib.import_module(record.simulator).start({}, clock)
    assert device.unit is not None, f"{record.name}'s simulator gives no unit to step"
    options, problems = parse_options(record.options, {}, record.name)
    assert not problems
    return device.unit, DeviceRunner(record.build(record.name, options, clock), device.link, clock)


def _run(unit: SteppedUnit, runner: DeviceRunner, steps: int) -> list[Reading]:
    readings: list[Reading] = []
    for _ in range(steps):
        if runner.state is DeviceState.STREAMING:
            unit.serve_once()
        readings += runner.step()
        while unit.has_output() and runner.state is DeviceState.STREAMING:
            readings += runner.step()
    return readings


def test_the_registry_yields_the_packet_families() -> None:
    assert {f.name for f in PACKET} >= {"trackir", "wiimote"}


@pytest.mark.parametrize("record", PACKET, ids=lambda f: f.name)
def test_a_packet_unit_streams_one_reading_per_report_in_order(record: Family) -> None:
    clock = FakeClock()
    unit, runner = _stepped(record, clock)
    readings = _run(unit, runner, 60)
    assert runner.state is DeviceState.STREAMING, runner.status
    assert len(readings) >= 40
    times = [r.t_host_ns for r in readings]
    assert times == sorted(times)
    assert runner.status.garbage_bytes == 0


@pytest.mark.parametrize("record", PACKET, ids=lambda f: f.name)
def test_a_packet_unit_unplugged_and_plugged_back_streams_again(record: Family) -> None:
    clock = FakeClock()
    unit, runner = _stepped(record, clock)
    assert _run(unit, runner, 20)
    unit.unplug()
    _run(unit, runner, 5)
    assert runner.status.state in (DeviceState.BACKOFF, DeviceState.CONNECTING)
    assert runner.status.last_error is not None
    unit.plug()
    assert _run(unit, runner, 80)
    assert state_now(runner) is DeviceState.STREAMING
    assert runner.status.reopens >= 1


# --- every family's record is complete


@pytest.mark.parametrize("record", FAMILY_RECORDS, ids=lambda f: f.name)
def test_the_record_names_a_simulator_that_serves_the_family(record: Family) -> None:
    assert record.simulator is not None, f"{record.name} has no simulator"
    module = importlib.import_module(record.simulator)
    assert callable(module.start)
    if record.serial_defaults is not None:
        model: FaultableModel = module.model_from_params({})
        assert model.baud == record.serial_defaults.baud, "the simulator and the driver default to one rate"
    assert record.description


@pytest.mark.parametrize("record", FAMILY_RECORDS, ids=lambda f: f.name)
def test_the_record_is_a_row_of_the_docs_table(record: Family) -> None:
    devices = (ROOT / "docs" / "devices.md").read_text()
    row = next((line for line in devices.splitlines() if line.startswith(f"| `{record.name}` |")), None)
    assert row is not None, f"docs/devices.md has no row for {record.name}"
    if record.serial_defaults is not None:
        s = record.serial_defaults
        assert f"{s.baud} {s.bytesize}{s.parity}{s.stopbits}" in row


def test_the_shipped_udev_rules_are_the_records() -> None:
    assert (ROOT / "systemd" / "60-capd-trackers.rules").read_text() == udev_rules()


@pytest.mark.parametrize("record", [f for f in FAMILY_RECORDS if f.usb_ids], ids=lambda f: f.name)
def test_every_usb_identity_is_in_the_udev_rules(record: Family) -> None:
    rules = udev_rules()
    for identity in record.usb_ids:
        assert f"{identity.vendor:04x}" in rules and f"{identity.product:04x}" in rules


# --- refusals in words


def test_a_fastrak_station_the_unit_lacks_is_a_sentence_saying_what_to_do() -> None:
    record = family("fastrak")
    assert record is not None
    setup = Setup(record, {"stations": "2"}, {"stations": [1, 2, 3]}, 0)
    clock = FakeClock()
    model = setup.model()
    model.set_origin(clock.now_ns())
    runner = DeviceRunner(setup.driver(clock), ModelLink(model, clock), clock)
    for _ in range(200):
        runner.step()
    assert runner.state is not DeviceState.STREAMING
    assert runner.status.last_error == (
        "FASTRAK on memory: station 3 is not connected on the unit: connect a sensor or remove it from stations"
    )

"""Every injectable fault, on every simulated family, survived by its driver in memory with a fake clock.

Each case runs a driver and a simulator paired through ``ModelLink`` for 8 s of fake time with one
fault 1.5 s in, then checks that the stream resumed by itself (every sensor reports again after
the fault is over) and that the counters say what happened.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from capd.clock import Clock, FakeClock, MonotonicClock
from capd.drivers.fastrak.driver import FastrakDriver, FastrakOptions
from capd.drivers.flock.driver import FlockDriver, FlockOptions
from capd.drivers.isotrak.driver import IsotrakDriver, IsotrakOptions
from capd.drivers.liberty.driver import LibertyDriver, LibertyOptions, PatriotDriver, PatriotOptions
from capd.drivers.lifecycle import Backoff, DeviceRunner, DeviceState, Driver
from capd.drivers.links.serial import SerialLink
from capd.drivers.wire import SerialSettings
from capd.frame import Sample
from capd.simulators.fastrak import FastrakModel
from capd.simulators.faults import FAULT_KINDS, Fault, FaultableModel, FaultInjector, parse_fault, parse_faults
from capd.simulators.flock import FlockModel
from capd.simulators.isotrak import IsotrakModel
from capd.simulators.liberty import LibertyModel
from capd.simulators.memory import ModelLink
from tests.units import ServedUnit, read_samples

FAULT_AT_S = 1.5
RUN_S = 8.0


@dataclass(frozen=True)
class Unit:
    name: str
    model: Callable[[], FaultableModel]
    driver: Callable[[Clock], Driver]
    sensors: tuple[int, ...]


UNITS = [
    Unit(
        "fastrak",
        lambda: FastrakModel(stations=2),
        lambda c: FastrakDriver("d", FastrakOptions(stations=[1, 2]), c),
        (1, 2),
    ),
    Unit(
        "liberty",
        lambda: LibertyModel(sensors=2),
        lambda c: LibertyDriver("d", LibertyOptions(sensors=[1, 2]), c),
        (1, 2),
    ),
    Unit(
        "patriot", lambda: LibertyModel("patriot", sensors=2), lambda c: PatriotDriver("d", PatriotOptions(), c), (1, 2)
    ),
    Unit("isotrak", lambda: IsotrakModel(stations=2), lambda c: IsotrakDriver("d", IsotrakOptions(), c), (1, 2)),
    Unit("flock", lambda: FlockModel(birds=3), lambda c: FlockDriver("d", FlockOptions(birds=3), c), (1, 2, 3)),
    Unit("flock-standalone", lambda: FlockModel(birds=1), lambda c: FlockDriver("d", FlockOptions(), c), (1,)),
]


def run_with(unit: Unit, fault: str) -> tuple[DeviceRunner, FaultInjector, list[Sample], set[DeviceState]]:
    clock = FakeClock()
    model = unit.model()
    model.set_origin(clock.now_ns())
    injector = FaultInjector(model, parse_faults(fault), clock.now_ns())
    runner = DeviceRunner(unit.driver(clock), ModelLink(injector, clock), clock, Backoff(0.25, 1.0))
    end_ns = clock.now_ns() + round(RUN_S * 1e9)
    samples: list[Sample] = []
    states: set[DeviceState] = set()
    for _ in range(50_000):
        if clock.now_ns() >= end_ns:
            break
        samples += [s for s in runner.step() if isinstance(s, Sample)]
        states.add(runner.state)
    return runner, injector, samples, states


def after(samples: list[Sample], t_ns: int) -> set[int]:
    return {s.channel for s in samples if s.t_host_ns > t_ns}


@pytest.mark.parametrize("unit", UNITS, ids=lambda u: u.name)
@pytest.mark.parametrize("fault", sorted(FAULT_KINDS))
def test_every_fault_is_survived_and_counted(unit: Unit, fault: str) -> None:
    spec = {
        "garbage": f"garbage@{FAULT_AT_S}:200",
        "torn": f"torn@{FAULT_AT_S}",
        "reset": f"reset@{FAULT_AT_S}",
        "unplug": f"unplug@{FAULT_AT_S}:1:2",
        "silent": f"silent@{FAULT_AT_S}:1.5",
        "baud": f"baud@{FAULT_AT_S}:57600:2",
    }[fault]
    runner, injector, samples, states = run_with(unit, spec)
    status = runner.status
    started = injector.fired[0][1]
    over = injector.fired[-1][1]
    assert runner.state is DeviceState.STREAMING, status
    assert after(samples, over + 500_000_000) == set(unit.sensors), "every sensor reports again"
    assert {s.channel for s in samples if s.t_host_ns < started} == set(unit.sensors)
    if fault in ("garbage", "torn"):
        assert status.garbage_bytes > 0
        assert status.resyncs >= 1
        assert status.reopens == 0  # resynced in the stream, no reconnect needed
    elif fault == "unplug":
        quiet = {s.channel for s in samples if started + 100_000_000 < s.t_host_ns < over}
        assert 1 not in quiet
        if len(unit.sensors) > 1:  # the others carry on; a standalone bird unplugged is a silent unit
            assert quiet == set(unit.sensors) - {1}
            assert status.reopens == 0
    elif fault in {"reset", "silent"}:
        assert DeviceState.RESYNCING in states
        assert status.reopens >= 1
        assert status.last_error is not None
    else:
        assert status.garbage_bytes > 0
        assert status.reopens >= 1
        assert status.last_error is not None


def test_fault_syntax() -> None:
    assert parse_fault("garbage") == Fault("garbage", 0.0)
    assert parse_fault("silent@2:1.5") == Fault("silent", 2.0, None, 1.5)
    assert parse_fault("silent@2::1.5") == Fault("silent", 2.0, None, 1.5)
    assert parse_fault("unplug@3:2:1") == Fault("unplug", 3.0, "2", 1.0)
    assert parse_fault("baud@1:9600") == Fault("baud", 1.0, "9600", None)
    assert parse_faults("torn@1, reset@2") == [Fault("torn", 1.0), Fault("reset", 2.0)]
    for bad in ("explode@1", "garbage@soon", "unplug@1:left", "baud@1:2:3:4"):
        with pytest.raises(ValueError, match="fault"):
            parse_fault(bad)


@pytest.mark.parametrize("unit", UNITS, ids=lambda u: u.name)
def test_wrong_baud_for_good_ends_in_a_clear_message(unit: Unit, caplog: pytest.LogCaptureFixture) -> None:
    runner, _, _, _ = run_with(unit, "baud@1.5:57600")
    assert runner.state is not DeviceState.STREAMING
    assert "rate?" in (runner.status.last_error or "")
    warned = [r.getMessage() for r in caplog.records if "is the unit set to another rate?" in r.getMessage()]
    assert warned, "the garbled stream was reported as a rate problem"
    assert runner.driver.display_name in warned[0]


@pytest.mark.parametrize("unit", UNITS, ids=lambda u: u.name)
@given(data=st.binary(max_size=300))
def test_a_simulator_takes_any_bytes_without_raising(unit: Unit, data: bytes) -> None:
    model = unit.model()
    model.receive(data, 1_000_000_000)
    model.poll(2_000_000_000)


@pytest.mark.pty
@pytest.mark.parametrize("unit", [UNITS[1], UNITS[4]], ids=lambda u: u.name)
def test_faults_over_a_real_pty_with_pyserial(unit: Unit, tmp_path: Path) -> None:
    clock = MonotonicClock()
    model = unit.model()
    now = clock.now_ns()
    model.set_origin(now)
    injector = FaultInjector(model, parse_faults("garbage@0.8:100,torn@1.2,reset@1.6"), now)
    served = ServedUnit(injector, tmp_path / unit.name)
    driver = unit.driver(clock)
    runner = DeviceRunner(driver, SerialLink(served.path, SerialSettings(baud=model.baud)), clock, Backoff(0.1, 0.5))
    try:
        read_samples(runner, 20)
        deadline = now + 8_000_000_000
        while len(injector.fired) < 3 and clock.now_ns() < deadline:
            runner.step()
        after_faults = read_samples(runner, 40)
    finally:
        runner.close()
        served.close()
    status = runner.status
    assert [kind for kind, _ in injector.fired] == ["garbage", "torn", "reset"]
    assert {s.channel for s in after_faults} == set(unit.sensors)
    assert status.garbage_bytes > 0
    assert status.resyncs >= 1
    assert status.reopens >= 1

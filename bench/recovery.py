"""Recovery benchmark: how long after a fault ends each serial family's frames flow again; not a test.

For every serial family in the registry, its driver and its simulator are paired in memory on a
fake clock (so the figures are the lifecycle's own, not the machine's) and the unit misbehaves
once, 1.5 s into the stream: its output lost for 3 s (``silent``), a 2 s baud glitch (``baud``),
or a power cycle (``reset``). Printed: seconds from the end of the fault (the unit speaking again,
or booting) to the first sample of every channel, and how many times the port was reopened.

    .venv/bin/python bench/recovery.py
"""

from __future__ import annotations

import importlib

from capd.clock import FakeClock
from capd.drivers import FAMILIES, family
from capd.drivers.lifecycle import Backoff, DeviceRunner
from capd.frame import Sample
from capd.simulators.faults import FaultInjector, parse_faults
from capd.simulators.memory import ModelLink

FAULTS = {"silent 3 s": "silent@1.5:3", "baud glitch 2 s": "baud@1.5:57600:2", "reset": "reset@1.5"}
RUN_S = 20.0


def recovery_s(name: str, fault: str) -> tuple[float, int]:
    record = family(name)
    assert record is not None and record.simulator is not None
    clock = FakeClock()
    model = importlib.import_module(record.simulator).model_from_params({})
    model.set_origin(clock.now_ns())
    injector = FaultInjector(model, parse_faults(fault), clock.now_ns())
    driver = record.build(name, record.options(), clock)
    runner = DeviceRunner(driver, ModelLink(injector, clock), clock, Backoff(0.25, 5.0))
    end_ns = clock.now_ns() + round(RUN_S * 1e9)
    samples: list[Sample] = []
    while clock.now_ns() < end_ns:
        samples += [s for s in runner.step() if isinstance(s, Sample)]
    over_ns = injector.fired[-1][1]
    first: dict[int, int] = {}
    for sample in samples:
        if sample.t_host_ns > over_ns:
            first.setdefault(sample.channel, sample.t_host_ns)
    if set(first) != set(driver.channels):
        return float("inf"), runner.status.reopens
    return (max(first.values()) - over_ns) / 1e9, runner.status.reopens


def main() -> None:
    serial = [n for n in FAMILIES if (r := family(n)) is not None and r.serial_defaults is not None]
    print(f"{'family':10}" + "".join(f"{k:>24}" for k in FAULTS))
    for name in serial:
        cells = []
        for fault in FAULTS.values():
            seconds, reopens = recovery_s(name, fault)
            cells.append(f"{seconds:8.3f} s, {reopens} reopens")
        print(f"{name:10}" + "".join(f"{c:>24}" for c in cells))


if __name__ == "__main__":
    main()

"""Decoder throughput benchmark: records/s each family's decoder (and driver) turns bytes into; not a test.

For every family, a stream of records as its simulator sends them (capd's own record layout for
that family, every sensor the unit can have) is decoded in chunks of about one USB/serial read,
first by the protocol decoder alone and then through the driver's ``decode`` into samples, on
one core. Each figure is compared with the unit's maximum record rate (over its fastest link):
the decoder must reach 100× it; the driver figure adds building the samples capd passes on.

    .venv/bin/python bench/decode.py [--seconds 1.0]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from capd.clock import FakeClock
from capd.drivers.fastrak import protocol as ft
from capd.drivers.fastrak.driver import CAPD_OUTPUT_LIST, FastrakDriver, FastrakOptions
from capd.drivers.flock import protocol as fp
from capd.drivers.flock.driver import FlockDriver, FlockOptions
from capd.drivers.isotrak import protocol as ip
from capd.drivers.isotrak.driver import IsotrakDriver, IsotrakOptions
from capd.drivers.liberty import protocol as lp
from capd.drivers.liberty.driver import LibertyDriver, LibertyOptions, PatriotDriver, PatriotOptions, output_list
from capd.drivers.lifecycle import DeviceStatus, Driver
from capd.drivers.wire import Decoder
from capd.simulators.fastrak import FastrakModel
from capd.simulators.flock import FlockModel
from capd.simulators.isotrak import IsotrakModel
from capd.simulators.liberty import LibertyModel

CHUNK = 512  # bytes per read, about what a 115200-baud port or a USB transfer hands over at once


@dataclass
class Case:
    family: str
    max_rate: float  # records/s the unit can send at most, on its fastest link
    stream: bytes
    records: int
    decoder: Callable[[], Decoder[Any]]
    driver: Callable[[], Driver]


def _liberty(family: str, sensors: int, rate: float) -> Case:
    model = LibertyModel(family, sensors=sensors)
    model.set_origin(0)
    model.binary = True
    items = output_list("quaternion")
    frames = [
        lp.encode_pno(model.record_for(s, round(i * 1e9 / rate), lp.CMD_CONTINUOUS), items)
        for i in range(300)
        for s in range(1, sensors + 1)
    ]

    def decoder() -> Decoder[Any]:
        built = lp.RecordDecoder()
        built.set_output_list(items)
        return built

    def driver() -> Driver:
        clock = FakeClock()
        if family == "patriot":
            built: LibertyDriver = PatriotDriver("bench", PatriotOptions(), clock)
        else:
            built = LibertyDriver("bench", LibertyOptions(sensors=list(range(1, sensors + 1))), clock)
        built.decoder.set_output_list(items)
        return built

    return Case(family, sensors * rate, b"".join(frames), len(frames), decoder, driver)


def _fastrak() -> Case:
    model = FastrakModel(stations=4)
    model.set_origin(0)
    fmt = ft.RecordFormat(True, CAPD_OUTPUT_LIST)
    records = [ft.encode_pose(model.record_for(1 + i % 4, i * 8_333_333), fmt) for i in range(1200)]

    def decoder() -> Decoder[Any]:
        built = ft.RecordDecoder()
        built.set_format(fmt)
        return built

    def driver() -> Driver:
        built = FastrakDriver("bench", FastrakOptions(), FakeClock())
        built.decoder.set_format(fmt)
        return built

    return Case("fastrak", 120.0, b"".join(records), len(records), decoder, driver)


def _isotrak() -> Case:
    model = IsotrakModel()
    model.set_origin(0)
    records = [ip.encode_pose(model.record_for(1 + i % 2, i * 16_666_667)) for i in range(1200)]
    return Case(
        "isotrak",
        60.0,
        b"".join(records),
        len(records),
        ip.RecordDecoder,
        lambda: IsotrakDriver("bench", IsotrakOptions(), FakeClock()),
    )


def _flock() -> Case:
    birds = 14
    model = FlockModel(birds=birds)
    model.set_origin(0)
    model.group_mode = True
    model.formats = dict.fromkeys(range(1, birds + 1), fp.FORMAT_POSITION_QUATERNION)
    records = [
        fp.encode_record(model.record_for(b, round(i * 1e9 / model.rate_hz)))
        for i in range(100)
        for b in range(1, birds + 1)
    ]
    options = FlockOptions(birds=birds, record_format="position/quaternion")
    return Case(
        "flock",
        birds * model.rate_hz,
        b"".join(records),
        len(records),
        lambda: fp.RecordDecoder(fp.FORMAT_POSITION_QUATERNION, group_mode=True),
        lambda: FlockDriver("bench", options, FakeClock()),
    )


def _rate(run_once: Callable[[], int], seconds: float) -> float:
    """Records per second over repeated passes lasting about ``seconds``."""
    done = 0
    start = time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        done += run_once()
    return done / elapsed


def measure(case: Case, seconds: float) -> tuple[float, float]:
    chunks = [case.stream[i : i + CHUNK] for i in range(0, len(case.stream), CHUNK)]

    def decode_only() -> int:
        decoder = case.decoder()
        count = sum(len(decoder.feed(chunk)) for chunk in chunks)
        assert count == case.records, f"{case.family}: {count} of {case.records} records decoded"
        return count

    def through_driver() -> int:
        driver = case.driver()
        status = DeviceStatus("bench", case.family, "bench")
        count = sum(len(driver.decode(chunk, 0, status)) for chunk in chunks)
        assert count == case.records, f"{case.family}: {count} of {case.records} samples"
        return count

    return _rate(decode_only, seconds), _rate(through_driver, seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="time per measurement")
    args = parser.parse_args()
    cases = [
        _fastrak(),
        _liberty("liberty", 16, 240.0),
        _liberty("patriot", 2, 60.0),
        _isotrak(),
        _flock(),
    ]
    print(f"{'family':8} {'max rec/s':>10} {'decoder rec/s':>14} {'x max':>7} {'driver rec/s':>13} {'x max':>7}")
    for case in cases:
        decoded, sampled = measure(case, args.seconds)
        verdict = "ok" if decoded >= 100 * case.max_rate else "BELOW 100x"
        print(
            f"{case.family:8} {case.max_rate:10.0f} {decoded:14,.0f} {decoded / case.max_rate:6.0f}x "
            f"{sampled:13,.0f} {sampled / case.max_rate:6.0f}x  decoder {verdict}"
        )


if __name__ == "__main__":
    main()

"""One reader for every streaming serial unit (``capd.drivers.streams``), on real pseudo-terminals
with the Liberty driver: every record of every unit delivered in order, and a unit that falls
silent, sends garbage or loses its line holds up none of the others."""

from __future__ import annotations

import os
import threading
import tty
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from capd.clock import FakeClock
from capd.drivers.liberty import protocol as lp
from capd.drivers.liberty.driver import LibertyDriver, LibertyOptions, output_list
from capd.drivers.lifecycle import DeviceIO, DeviceRunner, DeviceState, DeviceStatus
from capd.drivers.links.serial import SerialLink
from capd.drivers.streams import StreamReader
from capd.drivers.wire import SerialSettings
from capd.frame import Reading, Sample

ITEMS = output_list("quaternion")
STATIONS = (1, 2)
PASSES = 400  # bounds every wait below: a pass returns as soon as bytes arrive, or after 1 s


class Configured(LibertyDriver):
    """A Liberty already set to capd's output list and streaming (what ``configure`` leaves)."""

    def configure(self, io: DeviceIO, status: DeviceStatus) -> None:
        self.decoder.set_output_list(ITEMS)


@dataclass
class Unit:
    name: str
    master: int  # the unit's end of the line
    runner: DeviceRunner
    handed_back: threading.Event = field(default_factory=threading.Event)
    counts: list[int] = field(default_factory=list)  # the frame counts delivered, in order

    def send(self, count: int, garbage: bytes = b"") -> None:
        """One cycle of every station at frame ``count``, after ``garbage``."""
        records = (
            lp.PnoRecord(
                s, position=(1.0, 2.0, 3.0), quaternion=(1.0, 0.0, 0.0, 0.0), timestamp_ms=count, frame_count=count
            )
            for s in STATIONS
        )
        os.write(self.master, garbage + b"".join(lp.encode_pno(r, ITEMS) for r in records))


@contextmanager
def units(names: str, clock: FakeClock) -> Iterator[tuple[StreamReader, dict[str, Unit]]]:
    """Streaming units on pseudo-terminals, each handed to one ``StreamReader``."""
    found: dict[str, Unit] = {}

    def deliver(name: str, readings: Sequence[Reading]) -> None:
        found[name].counts += [r.device_seq for r in readings if isinstance(r, Sample) and r.device_seq is not None]

    streams = StreamReader(clock, deliver, {})
    try:
        for name in names:
            master, slave = os.openpty()
            tty.setraw(slave)
            link = SerialLink(os.ttyname(slave), SerialSettings(baud=115200))
            os.close(slave)  # the link opens its own
            driver = Configured(name, LibertyOptions(sensors=list(STATIONS)), clock)
            unit = found[name] = Unit(name, master, DeviceRunner(driver, link, clock))
            while unit.runner.state is not DeviceState.STREAMING:
                unit.runner.step()
            assert streams.take(name, unit.runner, unit.handed_back)
        yield streams, found
    finally:
        streams.close()
        for unit in found.values():
            unit.runner.close()
            if unit.master >= 0:
                os.close(unit.master)


def serve_until(streams: StreamReader, done: Callable[[], bool]) -> None:
    for _ in range(PASSES):
        if done():
            return
        streams.serve_once(1.0)
    assert done()


def serve_until_read(streams: StreamReader, cycles: int, *read: Unit) -> None:
    """Serve until each of ``read`` has delivered ``cycles`` cycles' records."""
    serve_until(streams, lambda: all(len(unit.counts) == cycles * len(STATIONS) for unit in read))


def every_cycle(counts: range) -> list[int]:
    return [c for c in counts for _ in STATIONS]


def test_every_unit_is_read_in_order_and_a_silent_one_is_resynced_then_handed_back(fake_clock: FakeClock) -> None:
    with units("abc", fake_clock) as (streams, found):
        a, b, c = found["a"], found["b"], found["c"]
        for count in range(60):
            a.send(count)
            b.send(1000 + count)
            serve_until_read(streams, count + 1, a, b)
            fake_clock.advance(0.1)  # c has been silent for count / 10 s
            streams.serve_once(0.0)
            if count == 6:  # past c's watchdog (0.5 s): resynced, still served here
                assert c.runner.state is DeviceState.RESYNCING
                assert not c.handed_back.is_set()
        # Past its patience (4 s more): c must be configured again, on its own thread.
        assert c.handed_back.is_set()
        assert c.runner.state is DeviceState.CONFIGURING
        assert a.counts == every_cycle(range(60))
        assert b.counts == every_cycle(range(1000, 1060))
        assert a.runner.state is b.runner.state is DeviceState.STREAMING
        assert not a.handed_back.is_set() and not b.handed_back.is_set()
        assert a.runner.status.records == b.runner.status.records == 120


def test_garbage_on_one_unit_is_counted_there_and_every_record_of_both_still_arrives(fake_clock: FakeClock) -> None:
    with units("ab", fake_clock) as (streams, found):
        a, b = found["a"], found["b"]
        for count in range(30):
            a.send(count, garbage=b"LY\x07junk" if count % 3 == 0 else b"")
            b.send(count)
            serve_until_read(streams, count + 1, a, b)
        assert a.counts == b.counts == every_cycle(range(30))
        assert a.runner.status.resyncs == 10
        assert a.runner.status.garbage_bytes == 10 * len(b"LY\x07junk")
        assert b.runner.status.garbage_bytes == b.runner.status.resyncs == 0


def test_a_unit_whose_line_drops_is_handed_back_and_the_others_read_on(fake_clock: FakeClock) -> None:
    with units("ab", fake_clock) as (streams, found):
        a, b = found["a"], found["b"]
        a.send(0)
        b.send(0)
        serve_until_read(streams, 1, a, b)
        os.close(a.master)  # the line drops: the host's end reads an error
        a.master = -1
        serve_until(streams, a.handed_back.is_set)
        assert a.runner.state is DeviceState.BACKOFF
        for count in range(1, 20):
            b.send(count)
            serve_until_read(streams, count + 1, b)
        assert b.counts == every_cycle(range(20))
        assert not b.handed_back.is_set()


def test_stopping_the_reader_hands_every_unit_back(fake_clock: FakeClock) -> None:
    with units("ab", fake_clock) as (streams, found):
        stop = threading.Event()
        thread = threading.Thread(target=streams.run, args=(stop,))
        thread.start()
        stop.set()
        streams.wake()
        thread.join(10)
        assert not thread.is_alive()
        assert all(unit.handed_back.wait(10) for unit in found.values())
        assert not streams.take("late", found["a"].runner, threading.Event())  # stopped: refuses more


def test_a_descriptor_no_selector_can_wait_on_is_handed_back_to_its_own_thread(
    fake_clock: FakeClock, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with units("a", fake_clock) as (streams, found), (tmp_path / "plain").open("wb") as plain:
        a = found["a"]
        streams.serve_once(0.0)  # the unit as it was handed over: waited on
        assert not a.handed_back.is_set()
        # Its runner handed over again, its link now naming a plain file's descriptor (epoll refuses those).
        b = Unit("b", -1, a.runner)
        monkeypatch.setattr(a.runner.link, "descriptor", plain.fileno)
        assert streams.take("b", b.runner, b.handed_back)
        serve_until(streams, b.handed_back.is_set)
        assert b.runner.state is DeviceState.STREAMING  # still streaming: its own thread reads it

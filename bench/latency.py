"""Added latency of the live path: last byte of a record written to a pty → its OSC datagram.

    python bench/latency.py [--case unit|floor|4x120|all] [--unit-frames N] [--frames N] [--realtime]
                            [--kworkers-fifo PRIORITY]

A FASTRAK simulator model answers the driver's set-up on a real pseudo-terminal; then this
script writes the records itself and notes the monotonic time just after each write returns
(the last byte is on the device side). ``capd run`` runs as a separate process, reading the pty
through the real driver and pyserial and sending capd-schema OSC to a loopback socket here; the
arrival time of the datagram that completes each frame is taken on receipt. Both times are
CLOCK_MONOTONIC, shared by the two processes. Which write a frame came from is known by
construction: after the settling cycles the unit pauses, so the first frame to arrive after it
resumes is the first cycle written then, and capd's frame numbers count the cycles on from it
(``numbered_from``); ``carried_latencies_ms`` is the matching every latency benchmark here shares
(not the frame's host time, which capd de-jitters). Prints median, p99 and max per case. This
script runs at real-time priority (above capd's readers) when permitted, so that its writes and
stamps are on time on a loaded machine.

Cases. ``unit`` drives the pty as a real unit sends: four stations sharing the FASTRAK's 120
updates a second, one record per write, each written when its last byte would have arrived on
a 115200-baud line (never faster than the line carries 10 bits a byte); a frame's latency runs
from its cycle's last record. ``4x120`` is the burst case: a whole cycle of stations in one
write, which hides the per-record cost. (A 16-station burst case is not here: a FASTRAK has
four receivers and capd's driver refuses more; the 16-sensor 240 Hz unit, a Liberty, is
bench/latency_families.py's.) ``--realtime`` sets ``[rig] realtime``.

The floor. ``floor`` (also run with ``unit``) is the unit case with a bare Python process in
capd's place, at the same priority (``--realtime``): a wait on the pty, one read, one datagram
per completed cycle. It is what the kernel and the language cost: the tty layer hands a pty's
bytes (as a serial or USB-serial port's) to its reader from a kernel worker thread at normal
priority (``kworker/u*``), so beside ``stress-ng`` a reader at real-time priority can still wait
behind the hogs before its data arrives. ``--kworkers-fifo P`` (root; for this benchmark only)
runs those kernel threads at SCHED_FIFO P for the run and puts them back afterwards: what a
studio machine would set up (``chrt`` at boot) to hold the same tail with a real port.

VRPN beside capd. When ``vrpn_server`` and ``vrpn_print_devices`` are on PATH, the unit case is
run a second time through VRPN's own server and FASTRAK driver (``vrpn_Tracker_Fastrak`` on the
pty, the same simulated unit answering its set-up), with ``vrpn_print_devices`` as the client:
each report of the last station is stamped as the client prints it (``stdbuf -oL``, one pipe hop
more than capd's datagram has), and the ratio of the medians is printed; otherwise that line
says it was skipped. With ``--realtime`` VRPN's server and client run at the real-time
priority capd's readers get (``chrt``), so that both are measured alike. To build them (nothing
of VRPN is part of capd; keep it outside the checkout): get https://github.com/vrpn/vrpn (its
submodules are not needed), then ``cmake -S vrpn -B vrpn/build -DCMAKE_BUILD_TYPE=Release
-DVRPN_USE_HID=OFF -DVRPN_USE_LOCAL_HIDAPI=OFF -DVRPN_USE_LOCAL_JSONCPP=OFF
-DVRPN_BUILD_PYTHON=OFF -DVRPN_BUILD_JAVA=OFF && cmake --build vrpn/build -j2 --target
vrpn_server vrpn_print_devices`` (about 20 minutes on two busy cores), and put
``vrpn/build/server_src`` and ``vrpn/build/client_src`` on PATH.

The pty, receiver and ``capd run`` harness and the latency arithmetic here serve
bench/latency_families.py, bench/lsl.py and bench/monitor.py too.
"""

from __future__ import annotations

import argparse
import os
import select
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import tty
from bisect import bisect_right
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from pythonosc.osc_bundle_builder import OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.osc_packet import OscPacket

from capd.drivers.fastrak import protocol as ft
from capd.drivers.liberty import protocol as lp
from capd.drivers.links.serial import READ_SIZE
from capd.frame import Channel, ChannelKind, Frame, RigLayout
from capd.osc import ntp_timetag
from capd.outputs.osc import FrameEncoder
from capd.realtime import PRIORITY, lock_memory
from capd.simulators.fastrak import FastrakModel
from capd.simulators.liberty import LibertyModel

CASES = {"4x120": (4, 120.0)}  # the burst case: a whole cycle per write
# The real-unit case: a FASTRAK with four stations sharing its 120 Hz updates, one record per write.
UNIT_STATIONS, UNIT_HZ, UNIT_BAUD = 4, 120.0, 115200
SETTLE_FRAMES = 100


def fastrak_config(tty: str, port: int, stations: int, extra_config: str, realtime: bool = False) -> str:
    return (
        f'[rig]\nname = "bench"\n{"realtime = true" if realtime else ""}\n\n'
        f'[[device]]\nname = "fastrak"\ndriver = "fastrak"\n'
        f'link = "serial://{tty}"\nstations = {list(range(1, stations + 1))}\n'
        f'watchdog_s = 2.0\n\n[[output]]\nkind = "osc"\ndestinations = ["127.0.0.1:{port}"]\n'
        f"{extra_config}\n"
    )


@contextmanager
def capd_on_a_pty(config: Callable[[str, int], str]) -> Iterator[tuple[int, socket.socket, subprocess.Popen[str]]]:
    """A pseudo-terminal, a loopback OSC receiver, and ``capd run`` in another process reading the
    pty and sending to the receiver, with the rig ``config(pty path, receiver port)`` gives: the
    pty's unit side, the receiver and the process; all closed afterwards."""
    master, slave = os.openpty()
    tty.setraw(slave)
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "bench.toml"
        path.write_text(config(os.ttyname(slave), receiver.getsockname()[1]))
        try:
            with capd_running(path) as capd:
                yield master, receiver, capd
        finally:
            os.close(master)
            os.close(slave)
            receiver.close()


@contextmanager
def capd_running(config: Path) -> Iterator[subprocess.Popen[str]]:
    """``capd run -c config`` in another process, ended afterwards (what it said printed if it failed)."""
    capd = subprocess.Popen(
        [sys.executable, "-m", "capd", "run", "-c", str(config)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        yield capd
    finally:
        capd.terminate()
        _, err = capd.communicate(timeout=20)
        if capd.returncode != 0:
            print(err, file=sys.stderr)


class Arrival(NamedTuple):
    """A frame's datagram here: when, and what capd's frame message says of it (sequence number,
    host time, device time, and capd's own latency: last byte read → frame encoded)."""

    arrived_ns: int
    seq: int
    host_ns: int
    device_ns: int
    own_ms: float


FRAME_MESSAGE = "/capd/bench/frame"
PAUSE_NS = 300_000_000  # the unit's pause after the settling frames: longer than any frame takes


class FrameArrivals:
    """capd's OSC datagrams as they arrive: when each frame's last sensor came, with what capd's
    frame message said of the frame (its sequence number, host time and device time).

    Datagrams are only stamped and kept while the run goes on, and decoded afterwards: decoding
    one with python-osc takes longer than capd takes to send the next, which would then be
    stamped late."""

    def __init__(self, last_address: str) -> None:
        self.last_address = last_address
        self._received: list[tuple[int, bytes]] = []

    @property
    def datagrams(self) -> int:
        return len(self._received)

    def receive(self, receiver: socket.socket) -> None:
        data = receiver.recv(65535)
        self._received.append((time.monotonic_ns(), data))

    @property
    def frames(self) -> list[Arrival]:
        """Every complete frame, in the order they arrived."""
        frames = []
        header = (0, 0, -1, 0.0)
        for arrived, data in self._received:
            messages = [m.message for m in OscPacket(data).messages]
            header = next((tuple(m.params[:4]) for m in messages if m.address == FRAME_MESSAGE), header)
            if any(m.address == self.last_address for m in messages):
                frames.append(Arrival(arrived, *header))
        return frames


def numbered_from(frames: list[Arrival], resumed_ns: int, first: int) -> list[tuple[int, int]]:
    """(arrival, number in the unit's stream) of the frames from the first to arrive after
    ``resumed_ns``: the unit paused, then at ``resumed_ns`` began the frame numbered ``first``,
    so the first frame to arrive after it is that one (every earlier frame arrived during the
    pause); capd's own sequence numbers count on from there, a frame it lost included."""
    start = next((k for k, frame in enumerate(frames) if frame.arrived_ns > resumed_ns), len(frames))
    if start == len(frames):
        return []
    anchor = frames[start].seq
    return [(frame.arrived_ns, first + frame.seq - anchor) for frame in frames[start:]]


def carried_latencies_ms(carried: dict[int, int], frames: list[tuple[int, int]]) -> np.ndarray:
    """Each frame's latency from the write that carried its last record: ``carried`` maps what a
    frame shows of that record (its number in the unit's stream, or the unit's own timestamp of
    it) to the time just after that write; ``frames`` are (arrival, that key). Frames whose key no
    write carried (the settling ones) are not counted.

    By the carrying write, not by the frame's host time: capd de-jitters that time onto the
    least-delayed arrivals, so it falls before the write whenever the write was late, and the
    frame would be charged to the write before it, a whole cycle more."""
    results = [arrived - carried[key] for arrived, key in frames if key in carried]
    return np.array(results, dtype=np.float64) / 1e6


class UnitWrites:
    """Every write to a simulated unit's pty, with its time (just after ``os.write`` returned) and
    whether the unit was streaming then (``streaming``): ``wrote`` is what a serving loop calls
    (``latency_families.serve_unit``), ``stamped`` reads a Liberty's writes back."""

    def __init__(self, streaming: Callable[[], bool] = lambda: True) -> None:
        self.written: list[tuple[int, bytes, bool]] = []  # when, what, whether the unit was streaming
        self._streaming = streaming

    def wrote(self, out: bytes) -> None:
        self.written.append((time.monotonic_ns(), out, self._streaming()))

    def times(self) -> list[int]:
        return [when for when, _, _ in self.written]

    def stamped(self, model: LibertyModel, station: int) -> dict[int, tuple[int, int]]:
        """For each timestamp (ms) the unit put on a record of ``station`` while streaming, the
        write that carried it and the record's frame count: the Liberty's records read back with
        the protocol module, in the output lists the driver configured."""
        decoder = lp.RecordDecoder()
        for listed, items in model.lists.items():
            decoder.set_output_list(items, [listed])
        carried: dict[int, tuple[int, int]] = {}
        for when, data, streaming in self.written:
            if not streaming:
                continue
            for record in decoder.feed(data):
                if isinstance(record, lp.PnoRecord) and record.station == station and record.timestamp_ms is not None:
                    carried.setdefault(record.timestamp_ms, (when, record.frame_count or 0))
        return carried


def write_times(stamped: dict[int, tuple[int, int]]) -> dict[int, int]:
    """``UnitWrites.stamped``'s answer as {timestamp: when its write returned}, what
    ``carried_latencies_ms`` matches frames with."""
    return {stamp: when for stamp, (when, _) in stamped.items()}


def summary(latencies: np.ndarray) -> str:
    return (
        f"{len(latencies)} frames, latency median {np.median(latencies):.3f} ms, "
        f"p99 {np.percentile(latencies, 99):.3f} ms, max {latencies.max():.3f} ms "
        "(budget: median <= 0.3 ms, p99 <= 1 ms)"
    )


def run_case(stations: int, rate_hz: float, frames: int, extra_config: str, realtime: bool = False) -> np.ndarray:
    def config(tty: str, port: int) -> str:
        return fastrak_config(tty, port, stations, extra_config, realtime)

    with capd_on_a_pty(config) as (master, receiver, capd):
        return _drive(master, receiver, (stations, rate_hz, frames), capd)


def _configured_model(master: int, stations: int, host: subprocess.Popen[Any]) -> FastrakModel:
    """A simulated FASTRAK that has answered the real driver's set-up on the pty, its own
    continuous output stopped: from then on the caller writes the records."""
    model = FastrakModel(stations=stations, baud=115200)
    model.set_origin(time.monotonic_ns())
    deadline = time.monotonic() + 60  # capd starting beside stress-ng can take most of it
    while not model.continuous:  # the real driver configures the simulated unit
        if time.monotonic() > deadline or host.poll() is not None:
            raise SystemExit("the driver did not configure the simulated FASTRAK in 60 s")
        readable, _, _ = select.select([master], [], [], 0.01)
        now = time.monotonic_ns()
        if readable:
            model.receive(os.read(master, 4096), now)
        out = model.poll(now)
        if out:
            os.write(master, out)
    model.continuous = False
    return model


def _drive(
    master: int,
    receiver: socket.socket,
    case: tuple[int, float, int],
    capd: subprocess.Popen[str],
    writes: list[int] | None = None,
) -> np.ndarray:
    """Drive one burst case (a whole cycle of stations per write, the unit pausing after the
    settling cycles); ``writes`` (when given) gets each cycle's write time."""
    stations, rate_hz, frames = case
    model = _configured_model(master, stations, capd)
    fmt = model.format_for(1)
    arrivals = FrameArrivals(f"/capd/bench/sensor/fastrak-{stations}")
    writes = [] if writes is None else writes
    period_ns = round(1e9 / rate_hz)
    next_write = time.monotonic_ns() + period_ns
    total = frames + SETTLE_FRAMES
    resumed_ns = 0
    stop_at = None
    while stop_at is None or time.monotonic_ns() < stop_at:
        now = time.monotonic_ns()
        if len(writes) < total and now >= next_write:
            cycle = b"".join(ft.encode_pose(model.record_for(s, now), fmt) for s in range(1, stations + 1))
            if len(writes) == SETTLE_FRAMES:
                resumed_ns = time.monotonic_ns()
            os.write(master, cycle)
            writes.append(time.monotonic_ns())
            next_write += period_ns + (PAUSE_NS if len(writes) == SETTLE_FRAMES else 0)
            if len(writes) == total:
                stop_at = time.monotonic_ns() + 500_000_000
        wait_s = max(0.0, (next_write - time.monotonic_ns()) / 1e9) if len(writes) < total else 0.05
        readable, _, _ = select.select([receiver.fileno(), master], [], [], wait_s)
        if master in readable:
            os.read(master, 4096)  # nothing to answer while streaming
        if receiver.fileno() in readable:
            arrivals.receive(receiver)
    if not arrivals.frames:
        raise SystemExit(f"no complete frame arrived ({arrivals.datagrams} datagrams, {len(writes)} cycles written)")
    carried = dict(enumerate(writes))
    return carried_latencies_ms(carried, numbered_from(arrivals.frames, resumed_ns, SETTLE_FRAMES))


def unit_schedule(stations: int, record_bytes: int, unit_hz: float, baud: int, start_ns: int) -> Iterator[int]:
    """When each record's last byte reaches the host from a real unit: one record per update of
    the unit (``unit_hz`` shared by its stations, as a FASTRAK's 120 Hz is), never faster than
    the line carries it (10 bits a byte at ``baud``); the unit pauses for ``PAUSE_NS`` after the
    settling cycles."""
    slot_ns = max(round(1e9 / unit_hz), record_bytes * 10 * 1_000_000_000 // baud)
    index = 1
    while True:
        yield start_ns + index * slot_ns + (PAUSE_NS if index > SETTLE_FRAMES * stations else 0)
        index += 1


def write_as_a_unit(
    master: int,
    model: FastrakModel,
    case: tuple[int, float, int, int],
    listen: int,
    on_readable: Callable[[], None],
) -> tuple[list[int], list[int]]:
    """Write the real-unit case's records on the pty, one per write, each when its last byte
    would arrive from a unit at ``unit_hz`` on a ``baud`` line, calling ``on_readable`` whenever
    ``listen`` has something (until half a second after the last record); the times just before
    each cycle's first record and just after its last."""
    stations, unit_hz, frames, baud = case
    fmt = model.format_for(1)
    cycle_starts: list[int] = []
    cycle_ends: list[int] = []
    schedule = unit_schedule(stations, fmt.length, unit_hz, baud, time.monotonic_ns())
    total = (frames + SETTLE_FRAMES) * stations
    written = 0
    next_write = next(schedule)
    stop_at = None
    while stop_at is None or time.monotonic_ns() < stop_at:
        now = time.monotonic_ns()
        if written < total and now >= next_write:
            station = written % stations + 1
            record = ft.encode_pose(model.record_for(station, now), fmt)
            if station == 1:
                cycle_starts.append(time.monotonic_ns())
            os.write(master, record)
            if station == stations:
                cycle_ends.append(time.monotonic_ns())
            written += 1
            next_write = next(schedule)
            if written == total:
                stop_at = time.monotonic_ns() + 500_000_000
        wait_s = max(0.0, (next_write - time.monotonic_ns()) / 1e9) if written < total else 0.05
        readable, _, _ = select.select([listen, master], [], [], wait_s)
        if master in readable:
            os.read(master, 4096)  # nothing to answer while streaming
        if listen in readable:
            on_readable()
    return cycle_starts, cycle_ends


def drive_as_a_unit(
    master: int, receiver: socket.socket, case: tuple[int, float, int, int], capd: subprocess.Popen[str]
) -> tuple[np.ndarray, np.ndarray]:
    """Drive the real-unit case through capd; the latencies (ms), each from the write of its
    cycle's last record, and capd's own figure for each frame (last byte read → encoded)."""
    stations = case[0]
    model = _configured_model(master, stations, capd)
    arrivals = FrameArrivals(f"/capd/bench/sensor/fastrak-{stations}")
    cycle_starts, cycle_ends = write_as_a_unit(
        master, model, case, receiver.fileno(), lambda: arrivals.receive(receiver)
    )
    if not arrivals.frames or len(cycle_starts) <= SETTLE_FRAMES:
        raise SystemExit(
            f"no complete frame arrived ({arrivals.datagrams} datagrams, {len(cycle_ends)} cycles written)"
        )
    frames = numbered_from(arrivals.frames, cycle_starts[SETTLE_FRAMES], SETTLE_FRAMES)
    own = np.array([frame.own_ms for frame in arrivals.frames if frame.arrived_ns > cycle_starts[SETTLE_FRAMES]])
    return carried_latencies_ms(dict(enumerate(cycle_ends)), frames), own


def encoder_ratio(stations: int, repeats: int = 2000) -> tuple[float, float]:
    """µs per frame for capd's encoder and for python-osc's builders making the same bytes.

    python-osc is handed the very messages capd encoded (decoded back into address, type tags
    and arguments), so the comparison holds whatever the schema carries."""
    layout = RigLayout(
        "bench", [Channel(f"fastrak-{i}", ChannelKind.SENSOR, "fastrak", i) for i in range(1, stations + 1)]
    )
    frame = Frame.empty(stations, seq=7, t_host_ns=time.monotonic_ns())
    frame.valid[:] = True
    encoder = FrameEncoder(layout, payload=65000)
    wall_s = 1_700_000_000.5  # exact in binary, so python-osc's float seconds give the same timetag
    timetag = ntp_timetag(round(wall_s * 1e9))
    start = time.perf_counter()
    for _ in range(repeats):
        (ours,) = encoder.datagrams(frame, timetag, 0.1)
    capd_us = (time.perf_counter() - start) / repeats * 1e6
    messages = [(m.message.address, m.message.dgram, list(m.message.params)) for m in OscPacket(ours).messages]
    tags = [_type_tags(dgram) for _, dgram, _ in messages]
    start = time.perf_counter()
    for _ in range(repeats):
        bundle = OscBundleBuilder(wall_s)  # type: ignore[arg-type]  # python-osc takes float seconds
        for (address, _, params), message_tags in zip(messages, tags, strict=True):
            builder = OscMessageBuilder(address)
            for tag, value in zip(message_tags, params, strict=True):
                builder.add_arg(value, tag)
            bundle.add_content(builder.build())
        theirs = bundle.build().dgram
    python_osc_us = (time.perf_counter() - start) / repeats * 1e6
    if theirs != ours:
        raise SystemExit("python-osc built different bytes: the encoder test should have caught this")
    return capd_us, python_osc_us


def _type_tags(dgram: bytes) -> str:
    start = dgram.index(b",")
    return dgram[start + 1 : dgram.index(b"\x00", start)].decode("ascii")


def run_unit_case(
    case: tuple[int, float, int, int], extra_config: str, realtime: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    def config(tty: str, port: int) -> str:
        return fastrak_config(tty, port, case[0], extra_config, realtime)

    with capd_on_a_pty(config) as (master, receiver, capd):
        return drive_as_a_unit(master, receiver, case, capd)


def floor_reader(tty_path: str, port: int, cycle_bytes: int, realtime: bool) -> int:
    """The floor, in a process of its own: the least any program reading the pty in Python can
    add. A wait on the pty, one read of what arrived, and one datagram per completed cycle that
    carries the cycle's number (so it is matched to the write that completed it); nothing else.
    With ``realtime`` at capd's reader priority with its memory locked, as capd's readers run.
    Ends when its stdin closes."""
    if realtime:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(PRIORITY))
        except OSError as exc:
            print(f"floor: not at real-time priority ({exc.strerror})", file=sys.stderr)
        problem = lock_memory()
        if problem is not None:
            print(f"floor: memory not locked ({problem})", file=sys.stderr)
    unit = os.open(tty_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.connect(("127.0.0.1", port))
    print("ready", flush=True)
    stdin = sys.stdin.fileno()
    pending, cycle = 0, 0
    while True:
        readable, _, _ = select.select([unit, stdin], [], [])
        if stdin in readable:
            return 0
        pending += len(os.read(unit, READ_SIZE))
        while pending >= cycle_bytes:
            pending -= cycle_bytes
            sender.send(cycle.to_bytes(8, "little"))
            cycle += 1


def run_floor_case(case: tuple[int, float, int, int], realtime: bool = False) -> np.ndarray:
    """The real-unit case with ``floor_reader`` in capd's place: the same simulated unit, the
    same writes; a cycle's latency is from the write of its last record to its datagram."""
    stations = case[0]
    model = FastrakModel(stations=stations, baud=case[3])
    model.set_origin(time.monotonic_ns())
    master, slave = os.openpty()
    tty.setraw(slave)
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    command = [sys.executable, __file__, "--floor-reader", os.ttyname(slave), str(receiver.getsockname()[1])]
    command += [str(stations * model.format_for(1).length), str(int(realtime))]
    reader = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    received: list[tuple[int, bytes]] = []
    try:
        assert reader.stdout is not None and reader.stdin is not None
        reader.stdout.readline()
        _, cycle_ends = write_as_a_unit(
            master, model, case, receiver.fileno(), lambda: received.append((time.monotonic_ns(), receiver.recv(64)))
        )
        reader.stdin.close()
        reader.wait(timeout=10)
    finally:
        if reader.poll() is None:
            stop(reader)
        os.close(master)
        os.close(slave)
        receiver.close()
    counted = {k: end for k, end in enumerate(cycle_ends) if k >= SETTLE_FRAMES}
    return carried_latencies_ms(counted, [(arrived, int.from_bytes(data, "little")) for arrived, data in received])


def vrpn_unit_case(case: tuple[int, float, int, int], realtime: bool = False) -> np.ndarray | None:
    """The real-unit case through VRPN's own server and FASTRAK driver, when ``vrpn_server`` and
    ``vrpn_print_devices`` are on PATH (None otherwise): the report of each cycle's last station,
    stamped as the client prints it (line-buffered), against the write of that record. With
    ``realtime`` both VRPN processes run at capd's real-time priority, as capd's readers do."""
    priority = ["chrt", "--fifo", str(PRIORITY)] if realtime else []
    server, client = shutil.which("vrpn_server"), shutil.which("vrpn_print_devices")
    if server is None or client is None:
        return None
    stations, baud = case[0], case[3]
    master, slave = os.openpty()
    tty.setraw(slave)
    with tempfile.TemporaryDirectory() as folder:
        config = Path(folder) / "vrpn.cfg"
        config.write_text(f"vrpn_Tracker_Fastrak Tracker0 {os.ttyname(slave)} {baud}\n")
        with socket.socket() as probe:
            probe.bind(("127.0.0.1", 0))
            port = probe.getsockname()[1]
        command = [server, "-f", str(config), "-millisleep", "0", "-NIC", "127.0.0.1", str(port)]
        vrpn = subprocess.Popen([*priority, *command], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=folder)
        printer = None
        try:
            model = _configured_model(master, stations, vrpn)
            printer = subprocess.Popen(
                [*priority, "stdbuf", "-oL", client, f"Tracker0@127.0.0.1:{port}"],
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
            )
            assert printer.stdout is not None
            return _drive_vrpn(master, printer.stdout.fileno(), model, case)
        finally:
            for process in (printer, vrpn):
                if process is not None:
                    stop(process)
            os.close(master)
            os.close(slave)


def stop(process: subprocess.Popen[Any]) -> None:
    """End ``process``: asked first, killed if it has not gone in a few seconds (vrpn_server
    waits to drain its serial port on the way out, which nobody reads any more)."""
    process.terminate()
    try:
        process.wait(timeout=5)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait(timeout=5)


def _drive_vrpn(master: int, printed: int, model: FastrakModel, case: tuple[int, float, int, int]) -> np.ndarray:
    stations = case[0]
    last_sensor = f"sensor {stations - 1}:".encode()  # VRPN counts sensors from 0
    reports: list[int] = []  # arrival of each last-station report
    pending = [b""]

    def read_printed() -> None:
        arrived = time.monotonic_ns()
        *lines, pending[0] = (pending[0] + os.read(printed, 65536)).split(b"\n")
        reports.extend(arrived for line in lines if last_sensor in line)

    # At once: VRPN resets a unit silent for a second or two; the client connects during the settling cycles.
    _, cycle_ends = write_as_a_unit(master, model, case, printed, read_printed)
    # Each last-station report follows the newest cycle end before it.
    results = [
        arrived - cycle_ends[i] for arrived in reports if (i := bisect_right(cycle_ends, arrived) - 1) >= SETTLE_FRAMES
    ]
    return np.array(results, dtype=np.float64) / 1e6


BENCH_PRIORITY = 45  # above capd's readers (capd.realtime.PRIORITY): the stamps must not wait for them


def stamp_promptly() -> None:
    """Run this script at real-time priority when permitted, in every case: the times it notes
    must be the writes' and arrivals', not those of a loaded machine getting round to it."""
    try:
        # Reset on fork: capd, started from here, must run at the priority its own config gives it.
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(BENCH_PRIORITY))
    except OSError:
        print("bench: not at real-time priority (no privilege): a loaded machine delays its own stamps too")


@contextmanager
def kworkers_at(priority: int | None) -> Iterator[None]:
    """With ``priority``, the kernel's unbound workqueue threads (``kworker/u*``) at SCHED_FIFO
    ``priority`` while the body runs, then back at the policy each had; how many, said after.

    A pty's bytes reach its reader through the tty layer's flip-buffer work, which runs on one
    of those threads at normal priority (so does a real serial or USB-serial port's): beside
    ``stress-ng`` it queues for a core behind the hogs before the reader even wakes. Opt-in and
    for this benchmark only (``--kworkers-fifo``); the kernel starts new workers at normal
    priority, so those that appear during the run are counted, not raised."""
    if priority is None:
        yield
        return
    before: dict[int, int] = {}
    for pid in unbound_kworkers():
        try:
            policy = os.sched_getscheduler(pid)
            os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(priority))
        except OSError:  # gone meanwhile, or no privilege
            continue
        before[pid] = policy
    try:
        yield
    finally:
        for pid, policy in before.items():
            with suppress(OSError):
                os.sched_setscheduler(pid, policy, os.sched_param(0))
    appeared = len(set(unbound_kworkers()) - set(before))
    print(f"kernel: {len(before)} unbound kworkers at SCHED_FIFO {priority} for the run ({appeared} started during it)")


def unbound_kworkers() -> list[int]:
    """The process ids of the kernel's unbound workqueue threads now."""
    found = []
    for task in Path("/proc").iterdir():
        if task.name.isdigit():
            with suppress(OSError):
                if (task / "comm").read_text().startswith("kworker/u"):
                    found.append(int(task.name))
    return found


def main() -> int:
    if sys.argv[1:2] == ["--floor-reader"]:
        tty_path, port, cycle_bytes, realtime = sys.argv[2:6]
        return floor_reader(tty_path, int(port), int(cycle_bytes), realtime == "1")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3000, help="frames per burst case")
    parser.add_argument("--unit-frames", type=int, default=900, help="frames (cycles) of the real-unit case")
    parser.add_argument("--case", choices=["unit", "floor", *CASES, "all"], default="all")
    parser.add_argument("--stages", default="", help="extra TOML appended to the rig config (stages)")
    parser.add_argument("--realtime", action="store_true", help="[rig] realtime = true (needs the privilege)")
    parser.add_argument(
        "--kworkers-fifo",
        type=int,
        metavar="PRIORITY",
        help="the kernel's unbound kworkers at SCHED_FIFO PRIORITY for the run, then as they were (root)",
    )
    args = parser.parse_args()
    stamp_promptly()
    with kworkers_at(args.kworkers_fifo):
        run_cases(args)
    return 0


def run_cases(args: argparse.Namespace) -> None:
    unit = (UNIT_STATIONS, UNIT_HZ, args.unit_frames, UNIT_BAUD)
    if args.case in ("all", "unit"):
        ours, own = run_unit_case(unit, args.stages, args.realtime)
        print(f"   unit: {summary(ours)}")
        print(
            f"         capd's own part (last byte read -> encoded): median {np.median(own):.3f} ms, "
            f"p99 {np.percentile(own, 99):.3f} ms, max {own.max():.3f} ms"
        )
    if args.case in ("all", "unit", "floor"):
        floor = run_floor_case(unit, args.realtime)
        print(f"  floor: {summary(floor)}")
        if args.case != "floor":
            print(
                f"   capd over the floor: median +{np.median(ours) - np.median(floor):.3f} ms, "
                f"p99 +{np.percentile(ours, 99) - np.percentile(floor, 99):.3f} ms"
            )
    if args.case in ("all", "unit"):
        theirs = vrpn_unit_case(unit, args.realtime)
        if theirs is None:
            print("   VRPN: skipped (no vrpn_server and vrpn_print_devices on PATH)")
        elif not len(theirs):
            print("   VRPN: no report of the last station arrived")
        else:
            ratio = np.median(ours) / np.median(theirs)
            print(f"   VRPN: {summary(theirs)}; capd/VRPN median {ratio:.2f}x")
    for name, (stations, rate) in CASES.items():
        if args.case not in ("all", name):
            continue
        latencies = run_case(stations, rate, args.frames, args.stages, args.realtime)
        print(f"{name:>7}: {summary(latencies)}")
    if args.case == "all":
        for stations in (4, 16):
            ours_us, theirs_us = encoder_ratio(stations)
            print(
                f"OSC encoding, {stations} sensors: capd {ours_us:.1f} us/frame, python-osc {theirs_us:.1f} "
                f"us/frame for the same bytes ({theirs_us / ours_us:.0f}x)"
            )


if __name__ == "__main__":
    raise SystemExit(main())

"""Added latency of the live path: last byte of a record written to a pty → its OSC datagram.

    python bench/latency.py [--frames N] [--case 4x120|16x240|all]

A FASTRAK simulator model answers the driver's set-up on a real pseudo-terminal; then this
script writes one full cycle of station records per frame at the case's rate and notes the
monotonic time just after the write returns (the last byte is on the device side). ``capd run``
runs as a separate process, reading the pty through the real driver and pyserial and sending
capd-schema OSC to a loopback socket here; the arrival time of the datagram that completes each
frame is taken on receipt. Both times are CLOCK_MONOTONIC, shared by the two processes. The
frame's own host time (stamped by capd when the bytes arrived) says which write it came from.
Prints median, p99 and max per case. The pty, receiver and ``capd run`` harness and the
latency arithmetic here serve bench/latency_families.py too.
"""

from __future__ import annotations

import argparse
import os
import select
import socket
import subprocess
import sys
import tempfile
import time
import tty
from bisect import bisect_right
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from pythonosc.osc_bundle_builder import OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.osc_packet import OscPacket

from capd.drivers.fastrak import protocol as ft
from capd.frame import Channel, ChannelKind, Frame, RigLayout
from capd.osc import ntp_timetag
from capd.outputs.osc import FrameEncoder
from capd.simulators.fastrak import FastrakModel

CASES = {"4x120": (4, 120.0), "16x240": (16, 240.0)}
SETTLE_FRAMES = 100


def fastrak_config(tty: str, port: int, stations: int, extra_config: str) -> str:
    return (
        f'[rig]\nname = "bench"\n\n[[device]]\nname = "fastrak"\ndriver = "fastrak"\n'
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
        capd = subprocess.Popen(
            [sys.executable, "-m", "capd", "run", "-c", str(path)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            yield master, receiver, capd
        finally:
            capd.terminate()
            _, err = capd.communicate(timeout=10)
            if capd.returncode != 0:
                print(err, file=sys.stderr)
            os.close(master)
            os.close(slave)
            receiver.close()


class FrameArrivals:
    """capd's OSC datagrams as they arrive: when each frame's last sensor came, with the host
    time capd stamped on the frame (which says which write it came from).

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
    def frames(self) -> list[tuple[int, int]]:
        """(arrival time, the frame's host time in capd) of every complete frame."""
        frames = []
        host_time = 0
        for arrived, data in self._received:
            messages = [m.message for m in OscPacket(data).messages]
            host_time = next((m.params[1] for m in messages if m.address == "/capd/bench/frame"), host_time)
            if any(m.address == self.last_address for m in messages):
                frames.append((arrived, host_time))
        return frames


def latencies_ms(writes: list[int], arrivals: list[tuple[int, int]], first_counted: int) -> np.ndarray:
    """Latency of each frame: its arrival minus the write that its capd host time follows, for
    frames from write ``first_counted`` on."""
    results = []
    for arrived, host_time in arrivals:
        index = bisect_right(writes, host_time) - 1
        if index >= max(first_counted, 0):
            results.append(arrived - writes[index])
    return np.array(results, dtype=np.float64) / 1e6


def summary(latencies: np.ndarray) -> str:
    return (
        f"{len(latencies)} frames, latency median {np.median(latencies):.3f} ms, "
        f"p99 {np.percentile(latencies, 99):.3f} ms, max {latencies.max():.3f} ms "
        "(budget: median <= 0.3 ms, p99 <= 1 ms)"
    )


def run_case(stations: int, rate_hz: float, frames: int, extra_config: str) -> np.ndarray:
    with capd_on_a_pty(lambda tty, port: fastrak_config(tty, port, stations, extra_config)) as (master, receiver, capd):
        return _drive(master, receiver, (stations, rate_hz, frames), capd)


def _drive(
    master: int,
    receiver: socket.socket,
    case: tuple[int, float, int],
    capd: subprocess.Popen[str],
    writes: list[int] | None = None,
) -> np.ndarray:
    """Drive one case; ``writes`` (when given) gets each cycle's write time."""
    stations, rate_hz, frames = case
    model = FastrakModel(stations=stations, baud=115200)
    model.set_origin(time.monotonic_ns())
    deadline = time.monotonic() + 20
    while not model.continuous:  # the real driver configures the simulated unit
        if time.monotonic() > deadline or capd.poll() is not None:
            raise SystemExit("capd did not configure the simulated FASTRAK in 20 s")
        readable, _, _ = select.select([master], [], [], 0.01)
        now = time.monotonic_ns()
        if readable:
            model.receive(os.read(master, 4096), now)
        out = model.poll(now)
        if out:
            os.write(master, out)
    model.continuous = False  # from here this script writes the records, at the case's rate
    fmt = model.format_for(1)
    arrivals = FrameArrivals(f"/capd/bench/sensor/fastrak-{stations}")
    writes = [] if writes is None else writes
    period_ns = round(1e9 / rate_hz)
    next_write = time.monotonic_ns() + period_ns
    total = frames + SETTLE_FRAMES
    stop_at = None
    while stop_at is None or time.monotonic_ns() < stop_at:
        now = time.monotonic_ns()
        if len(writes) < total and now >= next_write:
            cycle = b"".join(ft.encode_pose(model.record_for(s, now), fmt) for s in range(1, stations + 1))
            os.write(master, cycle)
            writes.append(time.monotonic_ns())
            next_write += period_ns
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
    return latencies_ms(writes, arrivals.frames, SETTLE_FRAMES)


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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--case", choices=[*CASES, "all"], default="all")
    parser.add_argument("--stages", default="", help="extra TOML appended to the rig config (stages)")
    args = parser.parse_args()
    for name, (stations, rate) in CASES.items():
        if args.case not in ("all", name):
            continue
        latencies = run_case(stations, rate, args.frames, args.stages)
        print(f"{name:>7}: {summary(latencies)}")
    for stations in (4, 16):
        ours, theirs = encoder_ratio(stations)
        print(
            f"OSC encoding, {stations} sensors: capd {ours:.1f} us/frame, python-osc {theirs:.1f} us/frame "
            f"for the same bytes ({theirs / ours:.0f}x)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

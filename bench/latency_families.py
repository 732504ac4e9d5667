"""Added latency per tracker family, last byte on the pty → the frame's OSC datagram; not a test.

    python bench/latency_families.py [--seconds 10] [--family liberty|patriot|isotrak|flock|all]

It prints figures. For each family its simulator model runs on this side of a real
pseudo-terminal at its own pace (Liberty 16 sensors at 240 Hz, as a Liberty HS delivers; Patriot
2 at 60 Hz; Isotrak II 2 sharing 60 Hz; a 4-bird Flock at 103 Hz), answering the real driver's
set-up; ``capd run`` reads the pty in another process and sends capd-schema OSC to a loopback
socket here. Each write's time is taken just after ``os.write`` returns; a frame's latency is its
datagram's arrival minus the last write before the host time capd stamped on the frame. Both are
CLOCK_MONOTONIC, shared by the two processes. bench/latency.py does the same for the FASTRAK.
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
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pythonosc.osc_packet import OscPacket

from capd.simulators.flock import FlockModel
from capd.simulators.isotrak import IsotrakModel
from capd.simulators.liberty import USB_BAUD_EQUIVALENT, LibertyModel
from capd.simulators.pty import SerialModel

SETTLE_S = 1.0


@dataclass(frozen=True)
class Case:
    family: str
    sensors: int
    model: Callable[[], SerialModel]
    device_keys: str  # the family's keys in the [[device]] table
    baud: int


CASES = {
    "liberty": Case("liberty", 16, lambda: LibertyModel(sensors=16, baud=USB_BAUD_EQUIVALENT),
                    f"sensors = {list(range(1, 17))}", 115200),
    "patriot": Case("patriot", 2, lambda: LibertyModel("patriot", sensors=2), "sensors = [1, 2]", 115200),
    "isotrak": Case("isotrak", 2, lambda: IsotrakModel(stations=2, baud=115200), "stations = [1, 2]", 115200),
    "flock": Case("flock", 4, lambda: FlockModel(birds=4), "birds = 4", 115200),
}  # fmt: skip


def run_case(case: Case, seconds: float) -> np.ndarray:
    master, slave = os.openpty()
    tty.setraw(slave)
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    port = receiver.getsockname()[1]
    with tempfile.TemporaryDirectory() as folder:
        config = Path(folder) / "bench.toml"
        config.write_text(
            "[http]\nenabled = false\n\n[control]\nenabled = false\n\n[discovery]\nenabled = false\n\n"
            f'[rig]\nname = "bench"\n\n[[device]]\nname = "unit"\ndriver = "{case.family}"\n'
            f'link = "serial://{os.ttyname(slave)}?baud={case.baud}"\n{case.device_keys}\nwatchdog_s = 2.0\n\n'
            f'[[output]]\nkind = "osc"\ndestinations = ["127.0.0.1:{port}"]\n'
        )
        capd = subprocess.Popen(
            [sys.executable, "-m", "capd", "run", "-c", str(config)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            return _serve(case, master, receiver, seconds, capd)
        finally:
            capd.terminate()
            _, err = capd.communicate(timeout=10)
            if capd.returncode != 0:
                print(err, file=sys.stderr)
            os.close(master)
            os.close(slave)
            receiver.close()


def _serve(case: Case, master: int, receiver: socket.socket, seconds: float, capd: subprocess.Popen[str]) -> np.ndarray:
    model = case.model()
    model.set_origin(time.monotonic_ns())  # type: ignore[attr-defined]
    last_address = f"/capd/bench/sensor/unit-{case.sensors}"
    writes: list[int] = []
    arrivals: list[tuple[int, int]] = []  # (arrival time, the frame's host time in capd)
    host_time = 0
    started: float | None = None
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        if started is None and arrivals:
            started = time.monotonic()
            deadline = started + SETTLE_S + seconds
        due = model.next_event_ns()
        wait_s = 0.005 if due is None else max(0.0, min(0.005, (due - time.monotonic_ns()) / 1e9))
        readable, _, _ = select.select([master, receiver.fileno()], [], [], wait_s)
        if master in readable:
            model.receive(os.read(master, 4096), time.monotonic_ns())
        out = model.poll(time.monotonic_ns())
        if out:
            os.write(master, out)
            writes.append(time.monotonic_ns())
        if receiver.fileno() in readable:
            data = receiver.recv(65535)
            arrived = time.monotonic_ns()
            messages = [m.message for m in OscPacket(data).messages]
            host_times = [m.params[1] for m in messages if m.address == "/capd/bench/frame"]
            if host_times:
                host_time = host_times[0]
            if any(m.address == last_address for m in messages):
                arrivals.append((arrived, host_time))
        if capd.poll() is not None:
            raise SystemExit(f"capd stopped while benchmarking {case.family}")
    if started is None:
        raise SystemExit(f"no complete {case.family} frame arrived in 30 s")
    settle_ns = round((started + SETTLE_S) * 1e9)
    latencies = []
    for arrived, stamped in arrivals:
        index = bisect_right(writes, stamped) - 1
        if index >= 0 and writes[index] >= settle_ns:
            latencies.append(arrived - writes[index])
    return np.array(latencies, dtype=np.float64) / 1e6


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--family", choices=[*CASES, "all"], default="all")
    args = parser.parse_args()
    for name, case in CASES.items():
        if args.family not in ("all", name):
            continue
        latencies = run_case(case, args.seconds)
        print(
            f"{name:>8} ({case.sensors} sensors): {len(latencies)} frames, latency median "
            f"{np.median(latencies):.3f} ms, p99 {np.percentile(latencies, 99):.3f} ms, "
            f"max {latencies.max():.3f} ms (budget: median <= 0.3 ms, p99 <= 1 ms)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

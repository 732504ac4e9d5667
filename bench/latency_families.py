"""Added latency per tracker family, last byte on the pty → the frame's OSC datagram; not a test.

    python bench/latency_families.py [--seconds 10] [--family liberty|patriot|isotrak|flock|all]

It prints figures. For each family its simulator model runs on this side of a real
pseudo-terminal at its own pace (Liberty 16 sensors at 240 Hz, as a Liberty HS delivers; Patriot
2 at 60 Hz; Isotrak II 2 sharing 60 Hz; a 4-bird Flock at 103 Hz), answering the real driver's
set-up; ``capd run`` reads the pty in another process and sends capd-schema OSC to a loopback
socket here. Each write's time is taken just after ``os.write`` returns; a frame's latency is its
datagram's arrival minus the write that carried its last record (``latency.carried_latencies_ms``):
for the Liberty and Patriot the write whose last sensor's record bears the unit's timestamp that
capd sends as the frame's device time. The Isotrak II and the Flock stamp nothing a frame shows,
so theirs is the last write before the host time capd stamped on the frame, which can be a
cycle off (said beside the figure). Both times are CLOCK_MONOTONIC, shared by the two processes.
bench/latency.py does the same for the FASTRAK, and lends this script its harness.
"""

from __future__ import annotations

import argparse
import os
import select
import socket
import subprocess
import time
from bisect import bisect_right
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from latency import FrameArrivals, UnitWrites, capd_on_a_pty, carried_latencies_ms, summary, write_times

from capd.simulators.faults import FaultableModel
from capd.simulators.flock import FlockModel
from capd.simulators.isotrak import IsotrakModel
from capd.simulators.liberty import USB_BAUD_EQUIVALENT, LibertyModel

SETTLE_S = 1.0


@dataclass(frozen=True)
class Case:
    family: str
    sensors: int
    model: Callable[[], FaultableModel]
    device_keys: str  # the family's keys in the [[device]] table
    baud: int


CASES = {
    "liberty": Case("liberty", 16, lambda: LibertyModel(sensors=16, baud=USB_BAUD_EQUIVALENT),
                    f"sensors = {list(range(1, 17))}", 115200),
    "patriot": Case("patriot", 2, lambda: LibertyModel("patriot", sensors=2), "sensors = [1, 2]", 115200),
    "isotrak": Case("isotrak", 2, lambda: IsotrakModel(stations=2, baud=115200), "stations = [1, 2]", 115200),
    "flock": Case("flock", 4, lambda: FlockModel(birds=4), "birds = 4", 115200),
}  # fmt: skip


def family_config(case: Case, tty: str, port: int) -> str:
    return (
        "[http]\nenabled = false\n\n[control]\nenabled = false\n\n[discovery]\nenabled = false\n\n"
        f'[rig]\nname = "bench"\n\n[[device]]\nname = "unit"\ndriver = "{case.family}"\n'
        f'link = "serial://{tty}?baud={case.baud}"\n{case.device_keys}\nwatchdog_s = 2.0\n\n'
        f'[[output]]\nkind = "osc"\ndestinations = ["127.0.0.1:{port}"]\n'
    )


def run_case(case: Case, seconds: float) -> tuple[np.ndarray, str]:
    with capd_on_a_pty(lambda tty, port: family_config(case, tty, port)) as (master, receiver, capd):
        return _serve(case, master, receiver, seconds, capd)


def serve_unit(
    model: FaultableModel,
    master: int,
    receiver: socket.socket,
    capd: subprocess.Popen[str],
    seconds: float,
    *,
    wrote: Callable[[bytes], None],
    got: Callable[[socket.socket], None],
    first_frame: Callable[[], bool],
    unit: str,
) -> int:
    """``model`` served on the pty ``master`` at its own pace until ``seconds`` after capd's first
    frame (``first_frame``) and ``SETTLE_S`` more: ``wrote`` sees each write just after it,
    ``got`` reads each datagram from ``receiver``. Returns when the settled part began (ns)."""
    model.set_origin(time.monotonic_ns())
    started: float | None = None
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        if started is None and first_frame():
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
            wrote(out)
        if receiver.fileno() in readable:
            got(receiver)
        if capd.poll() is not None:
            raise SystemExit(f"capd stopped while benchmarking {unit}")
    if started is None:
        raise SystemExit(f"no complete {unit} frame arrived in 30 s")
    return round((started + SETTLE_S) * 1e9)


def _serve(
    case: Case, master: int, receiver: socket.socket, seconds: float, capd: subprocess.Popen[str]
) -> tuple[np.ndarray, str]:
    """The case's latencies (ms), and how frames were matched to writes."""
    arrivals = FrameArrivals(f"/capd/bench/sensor/unit-{case.sensors}")
    model = case.model()
    liberty = model if isinstance(model, LibertyModel) else None  # a unit that stamps its records
    writes = UnitWrites(lambda: liberty is None or liberty.continuous)
    settled_ns = serve_unit(
        model,
        master,
        receiver,
        capd,
        seconds,
        wrote=writes.wrote,
        got=arrivals.receive,
        first_frame=lambda: bool(arrivals.frames),
        unit=case.family,
    )
    frames = [frame for frame in arrivals.frames if frame.arrived_ns >= settled_ns]
    if liberty is not None:
        keys = [(frame.arrived_ns, frame.device_ns // 1_000_000) for frame in frames]
        return carried_latencies_ms(write_times(writes.stamped(liberty, case.sensors)), keys), "by the carrying write"
    times = writes.times()
    keys = [(frame.arrived_ns, bisect_right(times, frame.host_ns) - 1) for frame in frames]
    return carried_latencies_ms(dict(enumerate(times)), keys), "by host time: the unit stamps nothing"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--family", choices=[*CASES, "all"], default="all")
    args = parser.parse_args()
    for name, case in CASES.items():
        if args.family not in ("all", name):
            continue
        latencies, matched = run_case(case, args.seconds)
        print(f"{name:>8} ({case.sensors} sensors): {summary(latencies)} (matched {matched})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Soak: N Liberty units × M sensors at a rate for a while, capd in one process and the simulators
in another; prints frames in/out/lost, CPU share, memory and latency. Not a test.

    python bench/soak.py [--devices 8] [--sensors 8] [--rate 240] [--seconds 600] [--profile 20]
                         [--sim-processes 2] [--realtime]

The simulators (``capd.simulators.liberty``, each unit on its own pseudo-terminal at the line
speed of a Liberty's USB pipe, a process's units served from one thread) run in
``--sim-processes`` child processes of this script, so
together they can use every core; ``capd run`` runs in another,
reading every unit through the real driver and sending capd-schema OSC to a loopback socket
here. Figures:

* frames: the leader's cycles capd made into frames (``frames_in`` of its status), the frames
  that arrived here, gaps in their sequence numbers, and records the units sent that capd never
  saw (gaps in each unit's own frame counter, ``frames_skipped``) — lost is the sum of the two;
  and the records the simulated units put on their lines beside those capd read;
* the simulators' side: cycles each unit made a second against its rate, how many writes came
  late and the latest (a simulator behind its schedule writes a backlog at once), and the bytes
  full ptys refused, split by side: in the simulators' late writes theirs, else capd's (it did
  not read in time), so that a run whose simulators fell behind says so instead of blaming capd;
* CPU share of ``capd run`` over the run (user + system, of one core), and its resident memory at
  the start, the middle and the end;
* latency: capd's own per frame (last byte read → frame encoded, the frame message's field),
  and from the frame's host time to the datagram's arrival here (both CLOCK_MONOTONIC);
* with ``--realtime``, ``[rig] realtime`` for capd, and the simulators and this script's receiver
  at a real-time priority above capd's (``chrt``): on a machine others load, the units then
  keep their rate as hardware does, and the figures are capd's, not the queue for a core;
* with ``--profile S`` and ``py-spy`` on PATH, where capd's time goes: the functions most often
  on CPU during S seconds in the middle of the run.
"""

from __future__ import annotations

import argparse
import collections
import json
import linecache
import os
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
from latency import capd_running

from capd.clock import MonotonicClock
from capd.drivers.liberty import protocol as lp
from capd.drivers.liberty.driver import output_list
from capd.simulators.faults import started
from capd.simulators.liberty import USB_BAUD_EQUIVALENT, LibertyModel, family_model
from capd.simulators.pty import LATE_NS, PtyServer, serve_together

RIG = f"soak{os.getpid()}"  # one rig per run: capd refuses a second rig of the same name on a host
FRAME_ADDRESS = f"/capd/{RIG}/frame".encode()
FRAME_ARGS = struct.Struct(">iqqf")  # ,ihhf: sequence, host time, device time, latency (ms)
SETTLE_S = 3.0  # after the first frame: the units configured, the caches warm
# Source that waits (a thread asleep or queued for a lock), not work.
WAITING = ("select(", "wait(", "poll(", "sleep(", "recv(", "accept(", "with self._lock")
ROOT = Path(__file__).resolve().parent.parent


def serve_simulators(units: int, sensors: int, rate_hz: float) -> int:
    """A simulator process: ``units`` Liberty units on ptys, served from one thread, their paths
    on the first line of stdout; then, for each line on stdin, each unit's figures so far
    (``unit_figures``); served until stdin closes (this script ended or stopped it)."""
    clock = MonotonicClock()
    params = {"sensors": str(sensors), "rate": str(rate_hz), "baud": str(USB_BAUD_EQUIVALENT)}
    models = [family_model("liberty", params) for _ in range(units)]
    servers = [PtyServer(started(model, params, clock), clock) for model in models]
    stop = threading.Event()
    thread = threading.Thread(target=serve_together, args=(servers, stop), daemon=True)
    thread.start()
    print(json.dumps([server.path for server in servers]), flush=True)
    for _ in sys.stdin:
        print(
            json.dumps([unit_figures(model, server) for model, server in zip(models, servers, strict=True)]), flush=True
        )
    stop.set()
    thread.join(5)
    for server in servers:
        server.close()
    return 0


def unit_figures(model: LibertyModel, server: PtyServer) -> dict[str, float]:
    """What a simulated unit has done so far: records it put on its line, cycles its line could
    not carry, bytes the full pty refused (all, and in writes the simulator made late), its late
    writes, and the latest of them since the last asking (which it forgets)."""
    latest_ms, server.most_late_ns = server.most_late_ns / 1e6, 0
    return {
        "records": model.records_sent,
        "cycles_dropped": model.cycles_dropped,
        "bytes_lost": server.bytes_lost,
        "bytes_lost_late": server.bytes_lost_late,
        "late_writes": server.late_writes,
        "latest_ms": latest_ms,
    }


UNIT_PRIORITY = 45  # above capd's readers (capd.realtime.PRIORITY): hardware does not wait for the host


def start_simulators(
    devices: int, sensors: int, rate_hz: float, processes: int, realtime: bool = False
) -> tuple[list[subprocess.Popen[str]], list[str]]:
    """``devices`` simulated units shared among ``processes`` simulator processes, and their ptys;
    with ``realtime`` the simulators run at real-time priority above capd's, as the units they
    stand for keep their rate whatever the host is doing."""
    shares = [devices // processes + (1 if k < devices % processes else 0) for k in range(processes)]
    priority = ["chrt", "--fifo", str(UNIT_PRIORITY)] if realtime else []
    started = [
        subprocess.Popen(
            [*priority, sys.executable, __file__, "--serve", str(share), str(sensors), str(rate_hz)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        for share in shares
        if share
    ]
    paths: list[str] = []
    for process in started:
        assert process.stdout is not None
        paths += json.loads(process.stdout.readline())
    return started, paths


def simulator_figures(sims: list[subprocess.Popen[str]]) -> list[dict[str, float]]:
    """Every simulated unit's ``unit_figures`` now, unit by unit."""
    figures: list[dict[str, float]] = []
    for process in sims:
        assert process.stdin is not None and process.stdout is not None
        process.stdin.write("count\n")
        process.stdin.flush()
        figures += json.loads(process.stdout.readline())
    return figures


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


def rig_config(paths: list[str], sensors: int, osc_port: int, http_port: int, realtime: bool) -> str:
    lines = [
        "[control]\nenabled = false\n\n[discovery]\nenabled = false\n",
        f'[http]\nlisten = "127.0.0.1:{http_port}"\n',
        f'[rig]\nname = "{RIG}"\nrealtime = {str(realtime).lower()}\n',
    ]
    for index, path in enumerate(paths):
        lines.append(
            f'[[device]]\nname = "unit{index}"\ndriver = "liberty"\nlink = "serial://{path}?baud={USB_BAUD_EQUIVALENT}"\n'
            f"sensors = {list(range(1, sensors + 1))}\nwatchdog_s = 2.0\n"
        )
    lines.append(f'[[output]]\nkind = "osc"\ndestinations = ["127.0.0.1:{osc_port}"]\n')
    return "\n".join(lines)


class Frames:
    """The frame messages that arrive, parsed as they come: (arrival, sequence, host time, latency)."""

    def __init__(self) -> None:
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind(("127.0.0.1", 0))
        self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 23)
        self.socket.settimeout(0.2)
        self.port: int = self.socket.getsockname()[1]
        self.rows: list[tuple[int, int, int, float]] = []
        self.datagrams = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        offset = len(FRAME_ADDRESS) + 4 - len(FRAME_ADDRESS) % 4 + 8  # padded address, ",ihhf" padded
        while not self._stop.is_set():
            try:
                data = self.socket.recv(65535)
            except TimeoutError:
                continue
            arrived = time.monotonic_ns()
            self.datagrams += 1
            at = data.find(FRAME_ADDRESS)
            if at >= 0:
                seq, host, _, latency = FRAME_ARGS.unpack_from(data, at + offset)
                self.rows.append((arrived, seq, host, latency))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.socket.close()


def process_figures(pid: int) -> tuple[float, int]:
    """CPU seconds (user + system) and resident bytes of ``pid`` now."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    cpu_s = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    rss = next(
        int(line.split()[1]) * 1024
        for line in Path(f"/proc/{pid}/status").read_text().splitlines()
        if line.startswith("VmRSS:")
    )
    return cpu_s, rss


def status(http_port: int) -> dict[str, Any]:
    with urllib.request.urlopen(f"http://127.0.0.1:{http_port}/api/status", timeout=5) as answer:
        found: dict[str, Any] = json.load(answer)
        data: dict[str, Any] = found.get("data", found)  # the answer's data: the pipeline's status
        return data


def profile(pid: int, seconds: float, folder: Path, realtime: bool) -> list[str]:
    """Where capd's time goes: the source lines most often on CPU (waits left out), as text.

    With ``realtime`` py-spy samples at the units' priority: at normal priority beside a
    real-time capd on a loaded machine it starved and never finished."""
    out = folder / "profile.txt"
    try:
        done = _record_profile(pid, seconds, out, ["chrt", "--fifo", str(UNIT_PRIORITY)] if realtime else [])
    except subprocess.TimeoutExpired:
        return [f"py-spy did not finish {seconds:g} s of sampling in {seconds + PROFILE_GRACE_S:g} s"]
    if done.returncode != 0 or not out.exists():
        return [f"py-spy failed: {done.stderr.strip()[-200:]}"]
    return _profile_lines(out, seconds)


PROFILE_GRACE_S = 60.0


def _record_profile(pid: int, seconds: float, out: Path, priority: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [
            *priority,
            "py-spy",
            "record",
            "--pid",
            str(pid),
            "--duration",
            str(round(seconds)),
            "--rate",
            "250",
            "--format",
            "raw",
            "--nonblocking",
            "--output",
            str(out),
        ],
        capture_output=True,
        text=True,
        check=False,
        timeout=seconds + PROFILE_GRACE_S,
    )


def _profile_lines(out: Path, seconds: float) -> list[str]:
    own: collections.Counter[str] = collections.Counter()
    within: collections.Counter[str] = collections.Counter()
    total = 0
    for line in out.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        frames = stack.split(";")
        if _waiting(frames[-1]):
            continue
        total += int(count)
        own[frames[-1]] += int(count)
        for name in {f.split(" (")[0] for f in frames}:
            within[name] += int(count)
    lines = [f"{total} samples on CPU in {seconds:.0f} s; most often running (own time):"]
    lines += [f"  {100 * n / total:5.1f} %  {name}" for name, n in own.most_common(12)]
    lines.append("  functions most often on the stack (inclusive):")
    lines += [f"  {100 * n / total:5.1f} %  {name}" for name, n in within.most_common(14)]
    return lines


def _waiting(frame: str) -> bool:
    """Whether a py-spy frame ("function (path:line)") is a thread waiting, by its source line."""
    where = frame.rpartition("(")[2].rstrip(")")
    path, _, line = where.rpartition(":")
    if not line.isdigit():
        return False
    candidates = [Path(path), ROOT / path, *(Path(p) / path for p in sys.path if p)]
    found = next((c for c in candidates if c.is_file()), None)
    text = linecache.getline(str(found), int(line)) if found else ""
    return any(call in text for call in WAITING) or frame.startswith(("select ", "wait ", "_wait_for_tstate_lock "))


def soak(
    devices: int, sensors: int, rate_hz: float, seconds: float, *, profile_s: float, sim_processes: int, realtime: bool
) -> int:
    sims, paths = start_simulators(devices, sensors, rate_hz, sim_processes, realtime)
    if realtime:
        # The receiver here too, so that a loaded machine does not delay its stamps; reset on
        # fork: capd, started from here, gets the priority its own config gives it.
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(UNIT_PRIORITY))
    frames = Frames()
    http_port = free_port()
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        config = folder / "soak.toml"
        config.write_text(rig_config(paths, sensors, frames.port, http_port, realtime))
        try:
            with capd_running(config) as capd:
                return _measure(
                    (capd, sims), frames, http_port, (devices, sensors, rate_hz, seconds, profile_s), folder
                )
        finally:
            for process in sims:
                process.communicate(timeout=20)  # closes its stdin: it stops
            frames.close()


def _measure(
    processes: tuple[subprocess.Popen[str], list[subprocess.Popen[str]]],
    frames: Frames,
    http_port: int,
    case: tuple[int, int, float, float, float],
    folder: Path,
) -> int:
    capd, sims = processes
    devices, sensors, rate_hz, seconds, profile_s = case
    realtime = ", realtime" if "realtime = true" in (folder / "soak.toml").read_text() else ""
    deadline = time.monotonic() + 60
    while not frames.rows:
        if time.monotonic() > deadline or capd.poll() is not None:
            raise SystemExit("no frame from capd within 60 s")
        time.sleep(0.1)
    time.sleep(SETTLE_S)
    first, sims_first = status(http_port), simulator_figures(sims)
    counted_from = len(frames.rows)
    start_ns = time.monotonic_ns()
    cpu_start, rss_start = process_figures(capd.pid)
    sims_start = sum(process_figures(sim.pid)[0] for sim in sims)
    time.sleep(max(seconds / 2 - profile_s / 2, 0))
    profile_lines = profile(capd.pid, profile_s, folder, bool(realtime)) if profile_s and _has_py_spy() else []
    _, rss_middle = process_figures(capd.pid)
    time.sleep(max(start_ns / 1e9 + seconds - time.monotonic(), 0))
    cpu_end, rss_end = process_figures(capd.pid)
    sims_end = sum(process_figures(sim.pid)[0] for sim in sims)
    wall_s = (time.monotonic_ns() - start_ns) / 1e9
    last, sims_last = status(http_port), simulator_figures(sims)
    time.sleep(0.5)  # the datagrams in flight
    rows = np.array(frames.rows[counted_from:], dtype=np.float64)
    made = last["frames_in"] - first["frames_in"]
    arrived = len(rows)
    gaps = int(np.sum(np.diff(rows[:, 1]) - 1)) if arrived > 1 else 0
    skipped = sum(d.get("frames_skipped", 0) for d in last["devices"]) - sum(
        d.get("frames_skipped", 0) for d in first["devices"]
    )
    read = sum(d["records"] - f["records"] for d, f in zip(last["devices"], first["devices"], strict=True))
    records = [
        (d["name"], (d["records"] - f["records"]) / sensors)
        for d, f in zip(last["devices"], first["devices"], strict=True)
    ]
    own = rows[:, 3] if arrived else np.zeros(1)
    host_to_here = (rows[:, 0] - rows[:, 2]) / 1e6 if arrived else np.zeros(1)
    expected = rate_hz * wall_s
    print(
        f"soak: {devices} devices x {sensors} sensors at {rate_hz:g} Hz for {wall_s:.0f} s{realtime} "
        f"(load average {os.getloadavg()[0]:.2f} at the end)"
    )
    print(
        f"  frames: made {made} (expected ~{expected:.0f}), arrived {arrived}, sequence gaps {gaps}, "
        f"unit records never read {skipped}: lost {gaps + skipped}"
    )
    units = [
        {k: b[k] - a[k] for k in a} | {"latest_ms": b["latest_ms"]} for a, b in zip(sims_first, sims_last, strict=True)
    ]
    sent = sum(u["records"] for u in units)
    print(
        f"  records: the units sent {sent:.0f}, capd read {read} (counted a moment apart: "
        f"a few cycles either way are in flight)"
    )
    per_unit = ", ".join(f"{n} {c / wall_s:.1f}" for n, c in records)
    print(f"  cycles read per second per unit: {per_unit}")
    for line in simulator_lines(units, sensors, rate_hz, wall_s):
        print(line)
    print(
        f"  CPU: {100 * (cpu_end - cpu_start) / wall_s:.1f} % of one core; RSS start {rss_start / 2**20:.1f} MiB, "
        f"middle {rss_middle / 2**20:.1f} MiB, end {rss_end / 2**20:.1f} MiB; the simulators "
        f"{100 * (sims_end - sims_start) / wall_s:.1f} % (the {os.cpu_count()} cores capd shares with them)"
    )
    print(
        f"  latency, capd's own (last byte -> encoded): median {np.median(own):.3f} ms, "
        f"p99 {np.percentile(own, 99):.3f} ms, max {own.max():.3f} ms"
    )
    print(
        f"  latency, frame host time -> datagram here: median {np.median(host_to_here):.3f} ms, "
        f"p99 {np.percentile(host_to_here, 99):.3f} ms, max {host_to_here.max():.3f} ms"
    )
    print(f"  output: {last['output_errors']} errors; ring overwritten {last['ring_overwritten']}")
    for line in profile_lines:
        print(line)
    return 0


def simulator_lines(units: list[dict[str, float]], sensors: int, rate_hz: float, wall_s: float) -> list[str]:
    """Whether the simulated units kept their rate and pace, and which side lost what the full
    ptys refused: in writes the simulators made late (a backlog at once), theirs; else capd's."""
    made = [u["records"] / sensors / wall_s for u in units]
    record = lp.HEADER_LENGTH + sum(map(lp.item_size, output_list("quaternion")))
    lost = sum(u["bytes_lost"] for u in units)
    lost_late = sum(u["bytes_lost_late"] for u in units)
    return [
        f"  the simulators: made {min(made):.1f}-{max(made):.1f} cycles per second per unit (rate {rate_hz:g}); "
        f"{sum(u['late_writes'] for u in units):.0f} writes more than {LATE_NS / 1e6:g} ms late, the latest "
        f"{max(u['latest_ms'] for u in units):.1f} ms; cycles their lines could not carry "
        f"{sum(u['cycles_dropped'] for u in units):.0f}",
        f"  the full ptys refused {lost:.0f} bytes (~{lost / record:.0f} records): {lost_late:.0f} in the "
        f"simulators' late writes (their side), {lost - lost_late:.0f} while they kept pace "
        "(capd's side: not read in time)",
    ]


def _has_py_spy() -> bool:
    return subprocess.run(["which", "py-spy"], capture_output=True, check=False).returncode == 0


def main() -> int:
    if sys.argv[1:2] == ["--serve"]:
        return serve_simulators(int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--devices", type=int, default=8)
    parser.add_argument("--sensors", type=int, default=8)
    parser.add_argument("--rate", type=float, default=240.0)
    parser.add_argument("--seconds", type=float, default=600.0)
    parser.add_argument("--profile", type=float, default=0.0, help="seconds of py-spy in the middle (if on PATH)")
    parser.add_argument("--sim-processes", type=int, default=2, help="processes the simulators share")
    parser.add_argument(
        "--realtime", action="store_true", help="[rig] realtime = true, simulators and receiver real-time (privilege)"
    )
    args = parser.parse_args()
    return soak(
        args.devices,
        args.sensors,
        args.rate,
        args.seconds,
        profile_s=args.profile,
        sim_processes=args.sim_processes,
        realtime=args.realtime,
    )


if __name__ == "__main__":
    raise SystemExit(main())

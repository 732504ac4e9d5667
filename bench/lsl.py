"""Added latency of the LSL output: last byte of a record written to a pty → the sample at an
LSL inlet in another process; and the outlet's CPU per frame.

    python bench/lsl.py [--frames N] [--case 4x120|16x240|all] [--cpu-frames N]

The latency half is ``bench/latency.py``'s harness with an ``[[output]] kind = "lsl"`` beside the
OSC one: this script writes one FASTRAK cycle per frame to the pty ``capd run`` reads, and an
inlet in a third process (this script with ``--inlet``) stamps each sample as ``pull_chunk``
hands it over. A sample's LSL timestamp is its frame's host time, which says which write it came
from; both latencies (OSC datagram, LSL sample) are printed per case. The CPU half pushes frames
at 240 Hz through an ``LslOutlet`` in this process with that inlet connected, and prints the CPU
the frame thread spends in ``send`` and the CPU of the whole process (liblsl's I/O threads
included), per frame. Everything stays on loopback (``loopback_api_config``, a session of its
own).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

SESSION = f"capd-bench-{uuid.uuid4().hex[:8]}"
INLET_SECONDS = 120.0  # an inlet process gives up after this long, whatever happens


def _configure_lsl() -> None:
    """Point liblsl (here and in every child) at a loopback configuration, before it loads."""
    if "CAPD_BENCH_LSL" in os.environ:
        return
    from capd.drivers.lsl.link import loopback_api_config  # noqa: PLC0415 - before liblsl loads

    path = Path(tempfile.gettempdir()) / f"{SESSION}.cfg"
    path.write_text(loopback_api_config(SESSION), encoding="utf-8")
    os.environ["LSLAPICFG"] = str(path)
    os.environ["CAPD_BENCH_LSL"] = "1"


def inlet_main(name: str, out: str) -> int:
    """Pull the stream ``name`` until stdin closes; save (arrival ns, LSL stamp as monotonic ns)."""
    import select  # noqa: PLC0415

    import pylsl  # noqa: PLC0415

    found = pylsl.resolve_byprop("name", name, 1, 30.0)
    if not found:
        print("no stream", flush=True)
        return 1
    inlet = pylsl.StreamInlet(found[0], max_chunklen=1)
    inlet.open_stream(10.0)
    offsets = []
    for _ in range(32):
        before = time.monotonic_ns()
        lsl = pylsl.local_clock()
        offsets.append((time.monotonic_ns() - before, lsl - (before + time.monotonic_ns()) / 2e9))
    lsl_minus_mono = min(offsets)[1]
    print("ready", flush=True)
    arrivals: list[int] = []
    stamps: list[float] = []
    deadline = time.monotonic() + INLET_SECONDS
    closing = False
    while time.monotonic() < deadline:
        _, times = inlet.pull_chunk(timeout=0.2 if closing else 0.05, max_samples=64, min_samples=1, as_numpy=True)
        now = time.monotonic_ns()
        arrivals += [now] * len(times)
        stamps += list(times)
        if closing and not len(times):
            break  # stdin closed and nothing more in flight
        if not closing and select.select([sys.stdin], [], [], 0)[0] and not sys.stdin.read(1):
            closing = True
    np.save(out, np.column_stack([np.array(arrivals, dtype=np.float64), (np.array(stamps) - lsl_minus_mono) * 1e9]))
    return 0


class InletProcess:
    """``bench/lsl.py --inlet`` in a child process."""

    def __init__(self, name: str, folder: str) -> None:
        self.out = str(Path(folder) / f"{name}.npy")
        self.process = subprocess.Popen(
            [sys.executable, __file__, "--inlet", name, "--out", self.out],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self.process.stdout is not None
        line = self.process.stdout.readline().strip()
        if line != "ready":
            raise SystemExit(f"the LSL inlet process did not connect ({line!r})")

    def finish(self) -> np.ndarray:
        """(arrival ns, acquisition ns on the monotonic clock) of every sample received."""
        assert self.process.stdin is not None
        self.process.stdin.close()
        self.process.wait(30)
        received: np.ndarray = np.load(self.out)
        return received


def latency_case(stations: int, rate_hz: float, frames: int, folder: str) -> tuple[np.ndarray, np.ndarray]:
    """OSC and LSL latencies (ms) of one case, from the same writes."""
    from latency import SETTLE_FRAMES, _drive, capd_on_a_pty, fastrak_config  # noqa: PLC0415

    name = f"bench-{uuid.uuid4().hex[:8]}"
    extra = f'[[output]]\nkind = "lsl"\nname = "{name}"\nrate_hz = {rate_hz}\n'
    writes: list[int] = []
    with capd_on_a_pty(lambda tty, port: fastrak_config(tty, port, stations, extra)) as (master, receiver, capd):
        inlet = InletProcess(name, folder)
        osc = _drive(master, receiver, (stations, rate_hz, frames), capd, writes)
        received = inlet.finish()
    lsl = []
    for arrived, acquired in received:
        index = int(np.searchsorted(writes, acquired, side="right")) - 1
        if index >= SETTLE_FRAMES:
            lsl.append(arrived - writes[index])
    return osc, np.array(lsl) / 1e6


def cpu_case(sensors: int, frames: int, folder: str) -> tuple[float, float, float]:
    """µs of CPU per frame at 240 Hz: the frame thread in ``send`` and the whole process; and the
    frame thread's when frames come back to back."""
    from capd.clock import MonotonicClock  # noqa: PLC0415
    from capd.frame import Channel, ChannelKind, Frame, RigLayout  # noqa: PLC0415
    from capd.outputs.lsl import LslOutlet, LslOutputOptions  # noqa: PLC0415

    layout = RigLayout("bench", [Channel(f"s-{i}", ChannelKind.SENSOR, "s", i) for i in range(1, sensors + 1)])
    name = f"bench-cpu-{uuid.uuid4().hex[:8]}"
    outlet = LslOutlet(LslOutputOptions(name=name, rate_hz=240.0), layout, MonotonicClock())
    outlet.open()
    inlet = InletProcess(name, folder)
    rng = np.random.default_rng(1)
    frame = Frame.empty(sensors)
    frame.valid[:] = True
    frame.positions[:] = rng.normal(size=(sensors, 3))
    thread_ns = 0
    process_start = time.process_time_ns()
    next_ns = time.monotonic_ns()
    for k in range(frames):
        next_ns += round(1e9 / 240)
        time.sleep(max(0.0, (next_ns - time.monotonic_ns()) / 1e9))
        frame.seq, frame.t_host_ns = k, time.monotonic_ns()
        before = time.thread_time_ns()
        outlet.send(frame)
        thread_ns += time.thread_time_ns() - before
    process_ns = time.process_time_ns() - process_start
    before = time.thread_time_ns()
    for k in range(frames):  # back to back: the cost with warm caches, as bench/latency.py's encoder figure
        frame.seq = k
        outlet.send(frame)
    warm_ns = time.thread_time_ns() - before
    received = inlet.finish()
    outlet.close()
    if len(received) < 2 * frames:
        print(f"  (the inlet got {len(received)} of {2 * frames} samples)")
    return thread_ns / frames / 1e3, process_ns / frames / 1e3, warm_ns / frames / 1e3


def summary(latencies: np.ndarray) -> str:
    return (
        f"{len(latencies)} frames, median {np.median(latencies):.3f} ms, "
        f"p99 {np.percentile(latencies, 99):.3f} ms, max {latencies.max():.3f} ms"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--case", choices=["4x120", "16x240", "all"], default="all")
    parser.add_argument("--cpu-frames", type=int, default=2400)
    parser.add_argument("--inlet", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args = parser.parse_args()
    _configure_lsl()
    if args.inlet:
        return inlet_main(args.inlet, args.out)
    cases = {"4x120": (4, 120.0), "16x240": (16, 240.0)}
    with tempfile.TemporaryDirectory() as folder:
        for label, (stations, rate) in cases.items():
            if args.case not in ("all", label):
                continue
            osc, lsl = latency_case(stations, rate, args.frames, folder)
            print(f"{label:>7}: OSC datagram: {summary(osc)}")
            print(f"{'':>7}  LSL inlet:    {summary(lsl)}")
        for sensors in (4, 16):
            thread_us, process_us, warm_us = cpu_case(sensors, args.cpu_frames, folder)
            print(
                f"LSL outlet, {sensors} sensors at 240 Hz: send {thread_us:.1f} us CPU/frame on the frame thread, "
                f"{process_us:.1f} us CPU/frame for the whole process (liblsl's threads included); "
                f"back to back {warm_us:.1f} us/frame"
            )
    Path(os.environ["LSLAPICFG"]).unlink(missing_ok=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

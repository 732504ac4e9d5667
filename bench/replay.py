"""Replay timing and seek speed: prints figures, asserts nothing; not a test.

    .venv/bin/python bench/replay.py [--seconds S] [--hour-rate HZ] [--skip-hour]

1. Send time against schedule: a synthetic take (41 markers at 120 Hz; 16 sensors at 240 Hz)
   replays through ``ReplaySource`` on the real clock, each frame going out through the real
   capd-schema OSC output to a loopback socket; the difference between the moment the datagram
   was sent and the frame's due time on the schedule is collected. Prints median, p99 and max
   (target p99 ≤ 1 ms).
2. Seek: a one-hour take (8 markers at ``--hour-rate``, one chunk per frame as live recording
   writes them) is written once; then opening it and getting the first frame at its middle
   through the index is timed, warm, and after asking the kernel to drop its page cache where
   that is allowed (target ≤ 50 ms).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import socket
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from capd.clock import MonotonicClock
from capd.frame import Channel, ChannelKind, Frame, RigLayout
from capd.outputs.osc import SPEC as OSC_SPEC
from capd.outputs.osc import OscOptions
from capd.rig_context import offline_context
from capd.takes.model import FrameBlock, TakeData, TakeHeader, regular_times_ns
from capd.takes.reader import TakeReader
from capd.takes.replay import ReplaySource
from capd.takes.writer import TakeFile, write_take

CASES = {
    "41 markers at 120 Hz": (41, ChannelKind.MARKER, 120.0),
    "16 sensors at 240 Hz": (16, ChannelKind.SENSOR, 240.0),
}


def synthetic_take(path: Path, channels: int, kind: ChannelKind, rate_hz: float, seconds: float) -> None:
    count = round(seconds * rate_hz)
    layout = RigLayout("bench", [Channel(f"c{i}", kind, "bench", i) for i in range(channels)])
    block = FrameBlock.of_size(count, channels)
    block.t_host_ns = regular_times_ns(0, count, rate_hz)
    block.positions = np.random.default_rng(1).normal(size=(count, channels, 3))
    block.valid[:] = True
    write_take(path, TakeData(TakeHeader(layout, rate_hz, 0, 0), block))


def send_lateness(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, in ms: (datagram sent) - (due on the schedule), and (handed over) - (due)."""
    clock = MonotonicClock()
    source = ReplaySource(path, clock)
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    context = offline_context(source.layout, source.rate_hz or 120.0, clock=clock)
    osc = OSC_SPEC.build(OscOptions(destinations=[f"127.0.0.1:{receiver.getsockname()[1]}"]), context)
    osc.open()
    sent: list[int] = []
    woken: list[int] = []

    def emit(frame: Frame) -> None:
        woken.append(clock.now_ns() - frame.t_host_ns)
        osc.send(frame)
        sent.append(clock.now_ns() - frame.t_host_ns)

    stop = threading.Event()
    try:
        source.run(stop, emit)
    finally:
        osc.close()
        receiver.close()
        source.close()
    return np.array(sent) / 1e6, np.array(woken) / 1e6


def write_hour(path: Path, rate_hz: float) -> int:
    count = round(3600 * rate_hz)
    layout = RigLayout("hour", [Channel(f"m{i}", ChannelKind.MARKER, "bench", i) for i in range(8)])
    header = TakeHeader(layout, rate_hz, 0, 0)
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    take = TakeFile(descriptor, header, frames_per_chunk=1)
    step = 3600
    positions = np.random.default_rng(2).normal(size=(step, 8, 3))
    for begin in range(0, count, step):
        block = FrameBlock.of_size(min(step, count - begin), 8)
        block.seq += begin
        block.t_host_ns = regular_times_ns(0, count, rate_hz)[begin : begin + len(block)]
        block.positions = positions[: len(block)]
        block.valid[:] = True
        take.write_block(block)
    take.finish()
    take.close()
    return count


def drop_page_cache(path: Path) -> bool:
    """Ask the kernel to forget the file's cached pages; False where that is not allowed."""
    try:
        descriptor = os.open(path, os.O_RDONLY)
        try:
            os.posix_fadvise(descriptor, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(descriptor)
        with open("/proc/sys/vm/drop_caches", "w") as control:
            control.write("1\n")
    except OSError:
        return False
    return True


def seek_ms(path: Path) -> tuple[float, int]:
    started = time.perf_counter_ns()
    with TakeReader(path) as reader:
        assert reader.t_first_ns is not None
        assert reader.t_last_ns is not None
        middle = (reader.t_first_ns + reader.t_last_ns) // 2
        block = next(reader.blocks(start_ns=middle))
        first_seq = int(block.seq[0])
    return (time.perf_counter_ns() - started) / 1e6, first_seq


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="length of each timing replay")
    parser.add_argument("--hour-rate", type=float, default=120.0, help="frame rate of the one-hour take")
    parser.add_argument("--skip-hour", action="store_true", help="only the timing part")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        for label, (channels, kind, rate) in CASES.items():
            path = Path(folder) / f"{rate:g}.take"
            synthetic_take(path, channels, kind, rate, args.seconds)
            late, woken = send_lateness(path)
            print(
                f"replay {label}, {len(late)} frames: send - schedule median {np.median(late):.3f} ms, "
                f"p99 {np.percentile(late, 99):.3f} ms, max {late.max():.3f} ms "
                f"(of which waking late: median {np.median(woken):.3f}, p99 {np.percentile(woken, 99):.3f} ms)"
            )
        print(
            f"load average while measuring: {' '.join(f'{v:.2f}' for v in os.getloadavg())} on {os.cpu_count()} cores"
        )
        if args.skip_hour:
            return
        hour = Path(folder) / "hour.take"
        started = time.perf_counter()
        frames = write_hour(hour, args.hour_rate)
        print(
            f"one-hour take: {frames} frames, {hour.stat().st_size / 1e6:.0f} MB, "
            f"written in {time.perf_counter() - started:.1f} s"
        )
        warm = [seek_ms(hour) for _ in range(5)]
        print(
            f"seek to the middle (open + index + first frame), warm: {min(w[0] for w in warm):.2f} ms best, "
            f"{max(w[0] for w in warm):.2f} ms worst; first frame seq {warm[0][1]} of {frames}"
        )
        if drop_page_cache(hour):
            cold, _ = seek_ms(hour)
            print(f"seek to the middle after dropping the page cache: {cold:.2f} ms")
        else:
            print("seek after dropping the page cache: not measured (not allowed here)")
        with contextlib.suppress(FileNotFoundError):
            hour.unlink()


if __name__ == "__main__":
    main()

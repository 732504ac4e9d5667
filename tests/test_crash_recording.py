"""Crash safety of recording, in real subprocesses: SIGKILL at random moments, and a full disk.

The child records 240 Hz frames through the real take output (its worker on a thread, as the
pipeline runs it) and prints each frame's time once it has been handed over. The parent kills it
at a random moment, then checks that ``capd takes verify`` opens what is left and that at most
the last 250 ms are missing. The disk-full child runs under RLIMIT_FSIZE (writes fail with
EFBIG, SIGXFSZ ignored) beside a live OSC output to this process: recording must stop with a
clear error while the OSC datagrams keep coming, and the take so far must stay valid.
"""

from __future__ import annotations

import random
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from capd.cli import main
from capd.takes.reader import TakeReader

CHILD = r"""
import resource, signal, sys, threading
from capd.clock import MonotonicClock
from capd.frame import Channel, ChannelKind, Frame, RigLayout
from capd.outputs.take import TakeOptions, TakeOutput

folder, rate = sys.argv[1], float(sys.argv[2])
limit, osc_port, frames_after_error = (int(word) for word in sys.argv[3:6])
clock = MonotonicClock()
layout = RigLayout("rig", [Channel(f"s{i}", ChannelKind.SENSOR, "dev", i) for i in range(16)])
take = TakeOutput(TakeOptions(folder=folder, name="crash", fsync_interval_s=0.25), layout, clock)
osc = None
if osc_port:
    from capd.outputs.osc import OscOptions, SPEC
    from capd.rig_context import offline_context
    osc = SPEC.build(OscOptions(destinations=[f"127.0.0.1:{osc_port}"]), offline_context(layout, 120.0, clock=clock))
    osc.open()
take.open()
if limit:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
stop = threading.Event()
writer = threading.Thread(target=take.worker(), args=(stop,))
writer.start()
print("path", take.path, flush=True)
start = clock.now_ns()
k = 0
sent_after_error = 0
while sent_after_error < frames_after_error:
    due = start + round(k * 1e9 / rate)
    pause = (due - clock.now_ns()) / 1e9
    if pause > 0:
        stop.wait(pause)  # pacing frames at the rig's rate; nothing sets stop before the end
    frame = Frame.empty(16, seq=k, t_host_ns=clock.now_ns())
    frame.valid[:] = True
    frame.positions[:] = k
    take.send(frame)
    if osc is not None:
        osc.send(frame)
    print("sent", k, frame.t_host_ns, flush=True)
    if take.error is not None:
        sent_after_error += 1
    k += 1
stop.set()
writer.join()
take.close()
print("error", take.error, flush=True)
print("recorded", take.status()["frames"], flush=True)
if osc is not None:
    osc.close()
"""


def _child(folder: Path, limit: int = 0, osc_port: int = 0, frames_after_error: int = 10**9) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", CHILD, str(folder), "240", str(limit), str(osc_port), str(frames_after_error)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.slow
def test_sigkill_at_a_random_moment_loses_at_most_250_ms(tmp_path: Path, seed: int) -> None:
    frames_before_kill = random.Random(seed).randint(30, 400)
    child = _child(tmp_path)
    assert child.stdout is not None
    try:
        path_line = child.stdout.readline().split()
        assert path_line[0] == "path", child.stderr.read() if child.stderr else ""
        last_sent_ns = 0
        for _ in range(frames_before_kill):
            word, _seq, t_ns = child.stdout.readline().split()
            assert word == "sent"
            last_sent_ns = int(t_ns)
        child.send_signal(signal.SIGKILL)
    finally:
        child.wait(timeout=30)
        child.stdout.close()
        if child.stderr is not None:
            child.stderr.close()
    assert child.returncode == -signal.SIGKILL
    part = Path(path_line[1])
    assert part.name == "crash.take.part"
    assert main(["takes", "verify", str(part)]) == 0
    with TakeReader(part) as reader:
        assert reader.t_last_ns is not None
        missing_s = (last_sent_ns - reader.t_last_ns) / 1e9
        assert missing_s <= 0.25, f"{missing_s * 1e3:.1f} ms missing after the kill"
        data = reader.read()
    assert list(data.frames.seq) == list(range(len(data.frames)))


@pytest.mark.slow
def test_disk_full_stops_recording_but_not_the_live_output(tmp_path: Path) -> None:
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.settimeout(0.05)
    port = receiver.getsockname()[1]
    frames_after_error = 60
    child = _child(tmp_path, limit=48_000, osc_port=port, frames_after_error=frames_after_error)
    datagrams = 0
    try:
        for _ in range(2000):  # bounded: 100 s at most, the child needs about one
            try:
                receiver.recv(65536)
                datagrams += 1
            except TimeoutError:
                if child.poll() is not None:
                    break
        out, err = child.communicate(timeout=30)
    finally:
        receiver.close()
        if child.poll() is None:
            child.kill()
            child.wait(timeout=30)
    assert child.returncode == 0, err
    lines = out.splitlines()
    sent = [line for line in lines if line.startswith("sent ")]
    error = next(line for line in lines if line.startswith("error "))
    recorded = int(next(line for line in lines if line.startswith("recorded ")).split()[1])
    assert "recording stopped" in error
    assert "file size limit" in error
    assert 0 < recorded <= len(sent) - frames_after_error
    assert datagrams >= len(sent), "the live OSC output stopped with the recording"
    # Closing tries once more to write the index; it fits in what the failed write gave back,
    # so the take is usually closed, else it stays a valid .part.
    (kept,) = [p for p in (tmp_path / "crash.take", tmp_path / "crash.take.part") if p.exists()]
    assert kept.stat().st_size <= 48_000
    assert main(["takes", "verify", str(kept)]) == 0
    with TakeReader(kept) as reader:
        assert reader.frame_count == recorded
        assert list(reader.read().frames.seq) == list(range(recorded))

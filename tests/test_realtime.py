"""``[rig] realtime``: a real ``capd run`` of two devices raises both readers to SCHED_FIFO where
permitted, and where refused says so in one line and streams as before."""

from __future__ import annotations

import logging
import os
import resource
import signal
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path

import pytest

from capd import realtime
from capd.realtime import PRIORITY, WAKE_LATENCY_DEVICE, RealTime
from tests.osc_receiver import OscReceiver

STOP_TIMEOUT_S = 10.0
NOBODY = 65534


def rig_config(port: int) -> str:
    return (
        "[http]\nenabled = false\n\n[control]\nenabled = false\n\n[discovery]\nenabled = false\n\n"
        '[rig]\nname = "rt"\nrealtime = true\n\n'
        '[[device]]\nname = "fastrak"\ndriver = "fastrak"\nlink = "sim://fastrak"\n\n'
        '[[device]]\nname = "second"\ndriver = "fastrak"\nlink = "sim://fastrak"\n\n'
        f'[[output]]\nkind = "osc"\ndestinations = ["127.0.0.1:{port}"]\n'
    )


def start_capd(tmp_path: Path, port: int, preexec: Callable[[], None] | None = None) -> subprocess.Popen[str]:
    config = tmp_path / "rt.toml"
    config.write_text(rig_config(port))
    config.chmod(0o644)
    tmp_path.chmod(0o777)  # the unprivileged user's lock folder and home
    env = {**os.environ, "XDG_RUNTIME_DIR": str(tmp_path), "HOME": str(tmp_path)}
    return subprocess.Popen(
        [sys.executable, "-m", "capd", "run", "-c", str(config)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tmp_path,
        preexec_fn=preexec,  # noqa: PLW1509 - the child changes user before exec
    )


def stop(process: subprocess.Popen[str]) -> str:
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=STOP_TIMEOUT_S)
    assert process.returncode == 0, err
    return err


def fifo_threads(pid: int) -> list[int]:
    """The threads of ``pid`` that run SCHED_FIFO at capd's priority."""
    found = []
    for task in os.listdir(f"/proc/{pid}/task"):
        tid = int(task)
        try:
            if os.sched_getscheduler(tid) == os.SCHED_FIFO and os.sched_getparam(tid).sched_priority == PRIORITY:
                found.append(tid)
        except OSError:  # a thread that ended meanwhile
            continue
    return found


def holds_wake_latency(pid: int) -> bool:
    """Whether ``pid`` has the PM QoS wake-up latency device open."""
    folder = f"/proc/{pid}/fd"
    for entry in os.listdir(folder):
        try:
            if os.readlink(f"{folder}/{entry}") == WAKE_LATENCY_DEVICE:
                return True
        except OSError:  # a descriptor closed meanwhile
            continue
    return False


def permitted() -> bool:
    return os.geteuid() == 0 or resource.getrlimit(resource.RLIMIT_RTPRIO)[0] >= PRIORITY


@pytest.mark.skipif(not permitted(), reason="needs root or an RLIMIT_RTPRIO of at least capd's priority")
def test_the_reader_runs_fifo_and_the_main_thread_does_not(tmp_path: Path) -> None:
    receiver = OscReceiver()
    process = start_capd(tmp_path, receiver.port)
    try:
        receiver.wait_for("/capd/rt/sensor/fastrak-4", 10, 20)
        raised = fifo_threads(process.pid)
        held = holds_wake_latency(process.pid)
    finally:
        err = stop(process)
        receiver.close()
    # The two devices' own readers and the one that reads both while they stream (capd.drivers.streams),
    # which sends to the outputs.
    assert len(raised) == 3, err
    assert process.pid not in raised
    assert held == os.path.exists(WAKE_LATENCY_DEVICE), err
    assert "realtime:" not in err


def unprivileged() -> None:
    """In the child before exec: no real-time allowance, and no root to bypass it."""
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    if os.geteuid() == 0:
        os.setgroups([])
        os.setgid(NOBODY)
        os.setuid(NOBODY)


@pytest.mark.skipif(not permitted(), reason="needs root or an RLIMIT_RTPRIO of at least capd's priority")
def test_without_the_wake_latency_device_a_reader_still_runs_real_time_and_it_is_said_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """As under systemd/capd.service without the udev rule: priority granted, the device not
    writable (here: absent). Memory is not locked, so as not to lock the test process's."""
    monkeypatch.setattr(realtime, "WAKE_LATENCY_DEVICE", str(tmp_path / "cpu_dma_latency"))
    monkeypatch.setattr(realtime, "lock_memory", lambda: None)
    realtime_threads = RealTime(enabled=True)
    promoted: list[bool] = []

    def read() -> None:
        promoted.append(realtime_threads.promote_current_thread())

    readers = [threading.Thread(target=read) for _ in range(2)]
    with caplog.at_level(logging.WARNING, logger="capd.realtime"):
        for reader in readers:
            reader.start()
            reader.join(STOP_TIMEOUT_S)
    assert promoted == [True, True]
    assert not realtime_threads.wake_latency_held
    said = [record.getMessage() for record in caplog.records]
    assert len(said) == 1, said
    assert str(tmp_path / "cpu_dma_latency") in said[0] and "udev-rules" in said[0]


def test_a_refusal_is_one_line_and_the_rig_streams_as_before() -> None:
    receiver = OscReceiver()
    # Not pytest's tmp_path: its parents are private to root, and the child runs as nobody.
    folder = tempfile.TemporaryDirectory(prefix="capd-rt-")
    process = start_capd(Path(folder.name), receiver.port, unprivileged)
    try:
        frames = receiver.wait_for("/capd/rt/frame", 20, 20)
        receiver.wait_for("/capd/rt/sensor/fastrak-4", 10, 10)
        raised = fifo_threads(process.pid)
    finally:
        err = stop(process)
        receiver.close()
        folder.cleanup()
    assert raised == []
    said = [line for line in err.splitlines() if "realtime:" in line]
    assert len(said) == 1, err
    assert "refused" in said[0] and "LimitRTPRIO" in said[0]
    sequences = [args[0] for args in frames]
    assert sequences == sorted(sequences)
    assert "Traceback" not in err

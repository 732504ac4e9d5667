"""``[rig] realtime``: a real ``capd run`` of two devices raises both readers to SCHED_FIFO where
permitted, and where refused says so in one line and streams as before."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import pytest

from capd.realtime import PRIORITY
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


def permitted() -> bool:
    return os.geteuid() == 0 or resource.getrlimit(resource.RLIMIT_RTPRIO)[0] >= PRIORITY


@pytest.mark.skipif(not permitted(), reason="needs root or an RLIMIT_RTPRIO of at least capd's priority")
def test_the_reader_runs_fifo_and_the_main_thread_does_not(tmp_path: Path) -> None:
    receiver = OscReceiver()
    process = start_capd(tmp_path, receiver.port)
    try:
        receiver.wait_for("/capd/rt/sensor/fastrak-4", 10, 20)
        raised = fifo_threads(process.pid)
    finally:
        err = stop(process)
        receiver.close()
    assert len(raised) == 2, err  # the two device readers; the outputs are sent on them
    assert process.pid not in raised
    assert "realtime:" not in err


def unprivileged() -> None:
    """In the child before exec: no real-time allowance, and no root to bypass it."""
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    if os.geteuid() == 0:
        os.setgroups([])
        os.setgid(NOBODY)
        os.setuid(NOBODY)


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

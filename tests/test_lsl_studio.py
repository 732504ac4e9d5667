"""A studio of two daemons on one machine: capd A streams its FASTRAK to LSL; capd B reads A's
stream with lsl:// beside its own Liberty, records one take of both and sends OSC. A is killed
and started again while B runs: B carries on, A's channels invalid meanwhile, then back."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pylsl
import pytest

from capd.takes.reader import read_take
from tests import lsl_env
from tests.osc_receiver import OscReceiver

CAPD = [sys.executable, "-m", "capd"]
QUIET = "[http]\nenabled = false\n\n[control]\nenabled = false\n\n[discovery]\nenabled = false\n\n"
WAIT_S = 30.0
VALID = 7  # the valid flag's place in a /sensor message


def daemon_a(path: Path, name: str, source_id: str) -> Path:
    path.write_text(
        QUIET + '[rig]\nname = "body"\n\n'
        '[[device]]\nname = "fastrak"\ndriver = "fastrak"\nlink = "sim://fastrak?stations=4"\n\n'
        f'[[output]]\nkind = "lsl"\nname = "{name}"\nsource_id = "{source_id}"\nrate_hz = 30.0\n'
    )
    return path


def daemon_b(path: Path, source_id: str, takes: Path, osc_port: int) -> Path:
    path.write_text(
        QUIET + '[rig]\nname = "studio"\nleader = "hands"\nstale_s = 0.2\n\n'
        '[[device]]\nname = "hands"\ndriver = "liberty"\nlink = "sim://liberty?sensors=2"\nsensors = [1, 2]\n\n'
        f'[[device]]\nname = "body"\ndriver = "lsl"\nlink = "lsl://source_id={source_id}"\n'
        'objects = ["fastrak-1", "fastrak-2", "fastrak-3", "fastrak-4"]\nwatchdog_s = 0.5\n\n'
        f'[[output]]\nkind = "osc"\ndestinations = ["127.0.0.1:{osc_port}"]\n\n'
        f'[[output]]\nkind = "take"\nfolder = "{takes}"\nname = "studio"\n'
    )
    return path


@pytest.fixture
def receiver() -> Iterator[OscReceiver]:
    osc = OscReceiver()
    yield osc
    osc.close()


def start(config: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*CAPD, "run", "-c", str(config)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ},
    )


def stop(process: subprocess.Popen[str]) -> str:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
    try:
        _, errors = process.communicate(timeout=WAIT_S)
    except subprocess.TimeoutExpired:
        process.kill()
        _, errors = process.communicate()
    return errors


def wait_for_valid(receiver: OscReceiver, address: str, valid: bool, frames: int = 3) -> int:
    """Wait until ``frames`` messages in a row at ``address`` have the valid flag ``valid``; return
    how many messages had come by then."""
    deadline = time.monotonic() + WAIT_S
    seen = receiver.count(address)
    while True:
        remaining = deadline - time.monotonic()
        assert remaining > 0, f"{address} never became {'valid' if valid else 'invalid'}"
        messages = receiver.wait_for(address, seen + 1, remaining)
        seen = len(messages)
        if len(messages) >= frames and all(bool(m[VALID]) == valid for m in messages[-frames:]):
            return seen


def test_b_carries_on_through_a_restart_of_a(tmp_path: Path, receiver: OscReceiver) -> None:
    name, source_id = lsl_env.unique("body"), lsl_env.unique("capd-a")
    config_a = daemon_a(tmp_path / "a.toml", name, source_id)
    takes = tmp_path / "takes"
    config_b = daemon_b(tmp_path / "b.toml", source_id, takes, receiver.port)
    remote, local = "/capd/studio/sensor/body-1", "/capd/studio/sensor/hands-1"
    a = start(config_a)
    b = start(config_b)
    errors: dict[str, str] = {}
    try:
        wait_for_valid(receiver, remote, True)
        first = pylsl.resolve_byprop("source_id", source_id, 1, WAIT_S)
        a.send_signal(signal.SIGKILL)  # no goodbye: the host dropped out
        errors["a (killed)"] = stop(a)
        wait_for_valid(receiver, remote, False)
        frames_while_down = receiver.count(local)
        a = start(config_a)
        wait_for_valid(receiver, remote, True)
        assert receiver.count(local) > frames_while_down  # B's own Liberty never stopped
        again = pylsl.resolve_byprop("source_id", source_id, 1, WAIT_S)
        assert first and again and again[0].source_id() == first[0].source_id() == source_id
        assert again[0].uid() != first[0].uid()  # a new outlet, found by the same source_id
    finally:
        errors["b"] = stop(b)  # B first: its take ends with A's channels valid
        errors["a"] = stop(a)
    assert b.returncode == 0, errors["b"]
    assert "Traceback" not in errors["b"], errors["b"]
    take = read_take(takes / "studio.take")
    names = take.header.layout.names
    assert names == ["hands-1", "hands-2", "body-1", "body-2", "body-3", "body-4"]
    seq = take.frames.seq
    assert np.array_equal(seq, np.arange(seq[0], seq[0] + len(seq)))  # no frame lost in B
    assert take.frames.valid[:, :2].all()
    body = take.frames.valid[:, 2:]
    assert (body.all(axis=1) == body.any(axis=1)).all()  # A's four sensors come and go together
    valid = body[:, 0]
    edges = [0, *(np.flatnonzero(np.diff(valid.astype(np.int8))) + 1).tolist(), len(valid)]
    runs = [(bool(valid[a]), b - a) for a, b in itertools.pairwise(edges)]
    # valid, invalid for the seconds A was away (hundreds of the Liberty's frames), valid again to
    # the end (a loaded machine may stall A past stale_s for a moment: short invalid runs do not count)
    assert runs[-1][0] is True, runs
    assert any(not ok and length >= 100 and 0 < i < len(runs) - 1 for i, (ok, length) in enumerate(runs)), runs
    # A's samples carry B's time of their acquisition: a remote sample is never from B's future
    times = take.frames.t_host_ns
    assert np.all(np.diff(times) >= 0)
    devices = {d["name"]: d for d in take.header.devices}
    assert devices["body"]["family"] == "lsl"

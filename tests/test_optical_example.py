"""The shipped example ``examples/optical-studio.toml`` run for real: ``capd run`` of six simulated
TrackIR cameras round the simulator's own motion, its body tracked, over OSC to loopback."""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from capd.simulators import trackir
from tests.osc_receiver import OscReceiver
from tests.test_optical_rig import own_rig_lock

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "optical-studio.toml"
TRACKED_FRAMES = 240  # two seconds of the body tracked
RUN_TIMEOUT_S = 300.0  # a bound on a hung rig only: a loaded machine is waited for


@pytest.fixture
def receiver() -> Iterator[OscReceiver]:
    osc = OscReceiver()
    yield osc
    osc.close()


class TrackedBody:
    """Frames whose body pose came valid, gathered as they arrive (for ``OscReceiver.wait_until``)."""

    def __init__(self) -> None:
        self.header: list[Any] | None = None
        self.poses: list[tuple[list[Any], list[Any]]] = []  # (frame header, body pose)
        self._read = 0

    def __call__(self, messages: list[tuple[str, list[Any]]]) -> bool:
        for address, args in messages[self._read :]:
            if address == "/capd/studio/frame":
                self.header = args
            elif address == "/capd/studio/sensor/body" and self.header is not None and args[7]:
                self.poses.append((self.header, args))
        self._read = len(messages)
        return len(self.poses) >= TRACKED_FRAMES


@pytest.mark.slow
@pytest.mark.timeout(RUN_TIMEOUT_S + 60)  # the suite's 120 s would cut short the wait for a loaded machine
def test_the_optical_studio_example_tracks_its_body(receiver: OscReceiver, tmp_path: Path) -> None:
    tracked = TrackedBody()
    command = [sys.executable, "-m", "capd", "run", "--config", str(EXAMPLE.relative_to(ROOT))]
    ports = ["--osc", f"127.0.0.1:{receiver.port}", "--http", "127.0.0.1:0", "--control", "127.0.0.1:0"]
    log = tmp_path / "capd-run.log"  # not a pipe read at the end, which a loaded rig's warnings would fill
    with log.open("w") as stderr:
        process = subprocess.Popen([*command, *ports], cwd=ROOT, stderr=stderr, text=True, env=own_rig_lock(tmp_path))
        try:
            receiver.wait_until(tracked, RUN_TIMEOUT_S)
        finally:
            process.send_signal(signal.SIGTERM)
            process.wait(timeout=30)
    err = log.read_text()
    assert process.returncode == 0, err
    assert "Traceback" not in err
    headers = [header for header, _ in tracked.poses]
    numbers = trackir.exposure_numbers([h[1] for h in headers], [h[2] for h in headers])
    back = [(i, numbers[i - 3 : i + 3].tolist()) for i in range(1, len(numbers)) if numbers[i] <= numbers[i - 1]]
    assert not back, back[:10]  # each exposure once, in order: forward jumps (frames lost) only
    motion = trackir.sample_paths()
    errors = [
        np.linalg.norm(np.array(pose[:3]) - motion.pose(k / trackir.RATE_HZ)[1])
        for k, (_, pose) in zip(numbers, tracked.poses, strict=True)
    ]
    assert float(np.median(errors)) < 0.001, (
        f"median {np.median(errors) * 1000:.1f} mm"
    )  # the body where the simulator put it

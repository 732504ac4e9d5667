"""``capd run`` with three simulated Wii Remotes round a moving four-marker prop: its 6-DOF pose over OSC."""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capd.optical.calibration import save_calibration
from capd.simulators import wiimote
from capd.simulators.volume import RigidBodyPath
from tests.osc_receiver import OscReceiver

FREE_PORTS = ("--http", "127.0.0.1:0", "--control", "127.0.0.1:0")  # never a fixed port in a test


@pytest.fixture
def receiver() -> Iterator[OscReceiver]:
    osc = OscReceiver()
    yield osc
    osc.close()


@pytest.mark.slow
def test_three_remotes_track_a_prop_through_capd_run(tmp_path: Path, receiver: OscReceiver) -> None:
    save_calibration(tmp_path / "remotes.toml", wiimote.remotes(3))
    lines = [
        '[rig]\nname = "props"\nkind = "optical"\nrate_hz = 100.0\n',
        f'[rig.assembler]\ncalibration = "{tmp_path / "remotes.toml"}"\n'
        f'bodies = [{{ name = "prop", markers = {wiimote.BODY.tolist()} }}]\n',
    ]
    for i in range(1, 4):
        device = f'name = "wii{i}"\ndriver = "wiimote"\nlink = "sim://wiimote?camera={i}"'
        lines.append(f"[[device]]\n{device}\nleds = {1 << (i - 1)}\n")
    lines.append(f'[[output]]\nkind = "osc"\ndestinations = ["127.0.0.1:{receiver.port}"]\n')
    config = tmp_path / "props.toml"
    config.write_text("\n".join(lines))
    process = subprocess.Popen(
        [sys.executable, "-m", "capd", "run", *FREE_PORTS, "-c", str(config)], stderr=subprocess.PIPE, text=True
    )
    try:
        # 250 tracked poses, however long a loaded machine takes to deliver them: their accuracy is what counts.
        receiver.wait_for("/capd/props/sensor/prop", 250, 90, accept=lambda args: args[7] == 1)
    finally:
        process.send_signal(signal.SIGTERM)
        _, err = process.communicate(timeout=15)
    assert process.returncode == 0, err
    with receiver._changed:
        messages = list(receiver.received.messages)
    path = RigidBodyPath(wiimote.BODY)
    position_errors: list[float] = []
    angle_errors: list[float] = []
    host_ns = 0
    for address, args in messages:
        if address == "/capd/props/frame":
            host_ns = args[1]
        elif address == "/capd/props/sensor/prop" and args[7] == 1:
            # The remotes expose at k/100 s of the monotonic clock; the frame leaves a little later.
            exposed = np.floor(host_ns / 1e7) / 100
            lag = min(
                range(4), key=lambda n: float(np.linalg.norm(np.array(args[:3]) - path.pose(exposed - n / 100)[1]))
            )
            rotation, position = path.pose(exposed - lag / 100)
            position_errors.append(float(np.linalg.norm(np.array(args[:3]) - position)))
            angle_errors.append(float(np.degrees((Rotation.from_quat(args[3:7]) * rotation.inv()).magnitude())))
    assert len(position_errors) >= 250
    assert np.median(position_errors) < 0.001
    assert np.median(angle_errors) < 0.2

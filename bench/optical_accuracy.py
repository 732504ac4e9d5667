"""Optical accuracy on any take: the simulated studio round a C3D take through ``capd run``; not a test.

    .venv/bin/python bench/optical_accuracy.py [--take PATH] [--cameras N] [--passes 1]

``--cameras`` simulated TrackIR cameras (six by default) on a circle round the take watch its
markers; ``capd calibrate --simulate trackir --take PATH`` solves their calibration from a
simulated wand wave and L-frame (not the simulator's truth); ``capd run`` runs the optical rig
(matching, triangulation, labelling from the take's first frame as start pose, live gap fill)
and streams OSC to a loopback port, which this bench reads. One pass through the take is scored
against the take itself: the RMS error of the labelled, measured markers seen by two cameras or
more (mm), and the share of labels that name the wrong marker (%). Bounds: ≤ 1 mm, ≤ 0.1 %.
"""

from __future__ import annotations

import argparse
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from pythonosc.osc_packet import OscPacket

from capd.simulators import trackir
from capd.simulators.volume import TakePaths

DEFAULT_TAKE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d" / "cmu_85_02.c3d"
CAPD = [sys.executable, "-m", "capd"]


def config_text(folder: Path, take: Path, cameras: int, port: int) -> str:
    lines = [
        '[rig]\nname = "studio"\nkind = "optical"\n',
        f'[rig.assembler]\ncalibration = "{folder / "calibration.toml"}"\nstart_pose = "{take}"\n',
    ]
    for number in range(1, cameras + 1):
        link = f"sim://trackir?camera={number}&cameras={cameras}&take={take}"
        lines.append(f'[[device]]\nname = "cam{number}"\ndriver = "trackir"\nlink = "{link}"\n')
    lines.append('[[stage]]\nkind = "fill"\n')
    lines.append(f'[[output]]\nkind = "osc"\ndestinations = ["127.0.0.1:{port}"]\n')
    return "\n".join(lines)


def receive(sock: socket.socket, frames: int, timeout_s: float) -> list[tuple[list[Any], dict[str, list[Any]]]]:
    """Frames received (header, markers by name) until ``frames`` have come or time is up."""
    received: list[tuple[list[Any], dict[str, list[Any]]]] = []
    deadline = time.monotonic() + timeout_s
    sock.settimeout(0.5)
    while len(received) < frames and time.monotonic() < deadline:
        try:
            datagram = sock.recv(65536)
        except TimeoutError:
            continue
        for item in OscPacket(datagram).messages:
            address, params = item.message.address, list(item.message.params)
            if address == "/capd/studio/frame":
                received.append((params, {}))
            elif address.startswith("/capd/studio/marker/") and received:
                received[-1][1][address.rsplit("/", 1)[1]] = params
    return received


def score(take: Path, cameras: int, received: list[tuple[list[Any], dict[str, list[Any]]]]) -> tuple[float, float, int]:
    """RMS error (mm), wrong labels (%) and frames scored, over one pass through the take."""
    volume = trackir.volume_for({"take": str(take), "cameras": str(cameras)})
    paths = volume.paths
    assert isinstance(paths, TakePaths)
    keys = [label.rsplit(":", 1)[-1] for label in paths.labels]
    everything = [f for f in received if len(f[1]) == len(keys)]
    found = next(i for i, (_, markers) in enumerate(everything) if sum(markers[k][3] for k in keys) > len(keys) // 2)
    headers = [header for header, _ in everything[found:]]
    arrived = np.array([int(h[1] * paths.rate_hz // 1_000_000_000) for h in headers])
    counted = np.array([round(h[2] * paths.rate_hz / 1e9) for h in headers])
    numbers = counted + 256 * int(np.median((arrived - counted) // 256))  # the cameras' 8-bit counter, unwrapped
    loop = len(paths.positions)
    passes = numbers // loop
    scored = np.bincount(passes - passes.min()).argmax() + passes.min()
    errors: list[float] = []
    wrong = labelled = 0
    everyone = np.ones(len(keys), dtype=bool)
    for k, (_, markers), p in zip(numbers, everything[found:], passes, strict=True):
        if p != scored:
            continue
        truth = paths.positions[k % loop]
        exists = paths.valid[k % loop]
        measured = np.array([markers[key][:3] for key in keys])
        valid = np.array([markers[key][3] == 1 and markers[key][4] == 0 for key in keys]) & exists
        twice = np.sum([volume.visible(c, truth, everyone)[2] for c in volume.cameras], axis=0) >= 2
        nearest = np.linalg.norm(measured[:, None] - np.where(exists[:, None], truth, np.inf)[None], axis=2).argmin(1)
        right = nearest == np.arange(len(keys))
        labelled += int(valid.sum())
        wrong += int((valid & ~right).sum())
        good = valid & right & twice
        errors += list(np.linalg.norm(measured[good] - truth[good], axis=1))
    rms_mm = float(np.sqrt(np.mean(np.square(errors)))) * 1000 if errors else float("nan")
    return rms_mm, 100.0 * wrong / max(labelled, 1), int(np.sum(passes == scored))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--take", type=Path, default=DEFAULT_TAKE)
    parser.add_argument("--cameras", type=int, default=6)
    args = parser.parse_args()
    take = args.take.resolve()
    paths = TakePaths.from_c3d(take)
    with tempfile.TemporaryDirectory() as name, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        folder = Path(name)
        sock.bind(("127.0.0.1", 0))
        calibrate = [*CAPD, "calibrate", "--simulate", "trackir", "--count", str(args.cameras), "--take", str(take)]
        output = ["-o", str(folder / "calibration.toml")]
        done = subprocess.run([*calibrate, *output], capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise SystemExit(f"capd calibrate failed: {done.stderr.strip()}")
        print(done.stdout.strip().splitlines()[-1])
        config = folder / "studio.toml"
        config.write_text(config_text(folder, take, args.cameras, sock.getsockname()[1]))
        process = subprocess.Popen([*CAPD, "run", "-c", str(config)], stderr=subprocess.PIPE, text=True)
        try:
            received = receive(sock, 2 * len(paths.positions) + 400, 120.0 + 2 * paths.duration_s)
        finally:
            process.send_signal(signal.SIGTERM)
            _, err = process.communicate(timeout=30)
        if process.returncode != 0:
            raise SystemExit(f"capd run failed: {err.strip()[-500:]}")
    rms_mm, wrong_percent, frames = score(take, args.cameras, received)
    print(
        f"{take.name}: {args.cameras} cameras, {frames} frames scored (one pass); "
        f"RMS {rms_mm:.3f} mm (bound 1), wrong labels {wrong_percent:.3f} % (bound 0.1); machine loaded"
    )


if __name__ == "__main__":
    main()

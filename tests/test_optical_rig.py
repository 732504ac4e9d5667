"""``capd run`` with an optical rig of six simulated TrackIR cameras round a real take, over OSC."""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from capd.optical.calibration import save_calibration
from capd.simulators import trackir
from capd.simulators.volume import TakePaths
from tests.osc_receiver import OscReceiver

CAPD = [sys.executable, "-m", "capd"]


@pytest.fixture
def receiver() -> Iterator[OscReceiver]:
    osc = OscReceiver()
    yield osc
    osc.close()


def studio_config(folder: Path, take: Path, port: int, cameras: list[str], calibrated: list[str] | None = None) -> Path:
    """A rig config for the simulated studio, with a calibration of ``calibrated`` cameras."""
    paths = TakePaths.from_c3d(take)
    studio = [c for c in trackir.studio(paths) if calibrated is None or c.name in calibrated]
    save_calibration(folder / "studio-calibration.toml", studio)
    lines = [
        '[rig]\nname = "studio"\nkind = "optical"\n',
        f'[rig.assembler]\ncalibration = "{folder / "studio-calibration.toml"}"\nstart_pose = "{take}"\n',
    ]
    for name in cameras:
        number = name.removeprefix("cam")
        lines.append(
            f'[[device]]\nname = "{name}"\ndriver = "trackir"\nlink = "sim://trackir?camera={number}&take={take}"\n'
        )
    lines.append('[[stage]]\nkind = "fill"\n')
    lines.append(f'[[output]]\nkind = "osc"\ndestinations = ["127.0.0.1:{port}"]\n')
    config = folder / "studio.toml"
    config.write_text("\n".join(lines))
    return config


def frames_of(messages: list[tuple[str, list[Any]]]) -> list[tuple[list[Any], dict[str, list[Any]]]]:
    frames: list[tuple[list[Any], dict[str, list[Any]]]] = []
    for address, args in messages:
        if address == "/capd/studio/frame":
            frames.append((args, {}))
        elif address.startswith("/capd/studio/marker/") and frames:
            frames[-1][1][address.rsplit("/", 1)[1]] = args
    return frames


def run_capd(config: Path, receiver: OscReceiver, frames: int) -> str:
    process = subprocess.Popen([*CAPD, "run", "-c", str(config)], stderr=subprocess.PIPE, text=True)
    try:
        receiver.wait_for("/capd/studio/frame", frames, 40)
    finally:
        process.send_signal(signal.SIGTERM)
        _, err = process.communicate(timeout=15)
    assert process.returncode == 0, err
    assert "Traceback" not in err
    return err


def test_six_cameras_through_capd_run(shared_data: Path, tmp_path: Path, receiver: OscReceiver) -> None:
    take = shared_data / "c3d" / "cmu_85_02.c3d"
    cameras = [f"cam{i}" for i in range(1, 7)]
    paths = TakePaths.from_c3d(take)
    # The simulated performer loops through the take on the monotonic clock; the rig finds its
    # labels when the take comes round to its first frame, the start pose (within 6.75 s).
    loop_frames = len(paths.positions)
    run_capd(studio_config(tmp_path, take, receiver.port, cameras), receiver, loop_frames + 400)
    with receiver._changed:
        messages = list(receiver.received.messages)
    keys = [label.rsplit(":", 1)[-1] for label in paths.labels]
    everything = [f for f in frames_of(messages) if len(f[1]) == len(keys)]
    found = next(i for i, (_, markers) in enumerate(everything) if sum(markers[k][3] for k in keys) > 30)
    # Score one pass through the take: where it loops, the performer jumps back across the room,
    # which no performer does (the rig loses everyone and starts again from the start pose).
    frames = everything[found:]
    passes = np.array([int(h[1] * paths.rate_hz // 1_000_000_000) // loop_frames for h, _ in frames])
    scored = np.bincount(passes - passes.min()).argmax() + passes.min()
    frames = [f for f, p in zip(frames, passes, strict=True) if p == scored]
    assert len(frames) > 300
    errors: list[float] = []
    filled = wrong = labelled = 0
    for header, markers in frames:
        # The cameras expose at k/120 s of the monotonic clock; the frame leaves later, by as much
        # as the readers lag behind on a loaded machine (the exposure's own time is not sent).
        k = int(header[1] * paths.rate_hz // 1_000_000_000)
        measured = np.array([markers[key][:3] for key in keys])
        valid = np.array([markers[key][3] == 1 and markers[key][4] == 0 for key in keys])
        filled += sum(markers[key][4] for key in keys)
        if not valid.any():
            continue
        # Up to 2 s back: on a loaded machine the six simulated cameras and the rig share two cores,
        # and frames can leave well after their exposure without being any less right.
        candidates = [paths.positions[(k - lag) % len(paths.positions)] for lag in range(240)]
        # The instant whose pose fits best (misses capped at 5 cm, so one wrong label cannot steer it).
        truth = min(
            candidates,
            key=lambda t: float(np.mean(np.minimum(np.linalg.norm(measured[valid] - t[valid], axis=1), 0.05) ** 2)),
        )
        nearest = np.linalg.norm(measured[valid][:, None] - truth[None], axis=2).argmin(axis=1)
        right = nearest == np.flatnonzero(valid)
        labelled += int(valid.sum())
        wrong += int((~right).sum())
        errors += list(np.linalg.norm(measured[valid][right] - truth[valid][right], axis=1))
    rms_mm = float(np.sqrt(np.mean(np.square(errors)))) * 1000
    assert np.median(errors) < 0.0005
    assert rms_mm < 2.0, f"RMS {rms_mm:.2f} mm"  # deterministic, with every camera: under 1 mm
    # Live, on a shared machine, readers fall behind and some frames go out without a camera or
    # two; the bounds are looser than the 1 mm RMS and 0.1 % the deterministic run of
    # tests/test_optical_volume.py holds to (measured live: 0.45-0.8 mm RMS, 0-1 % of labels
    # wrong when the rig found its labels late, off the start pose).
    assert wrong / labelled < 0.005, f"{wrong} of {labelled} labels wrong"
    assert filled > 0  # the occluded markers come filled, and flagged so

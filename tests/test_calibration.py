"""Tests of calibration: L-frame pose, wand wave bundle adjustment, and calibration files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capd.cli import main
from capd.errors import FormatError
from capd.optical.calibration import (
    LFrame,
    Wand,
    calibrate,
    label_lframe,
    load_calibration,
    save_calibration,
    solve_pnp,
)
from capd.optical.camera import Camera, Intrinsics
from capd.simulators.volume import ring_of_cameras, still_markers, wand_wave

LENS = Intrinsics(640, 480, 600.0, 600.0, 319.5, 239.5, (-0.1, 0.02, 0.0005, -0.0004, 0.0))
NOISE_PX = 0.08


def _truth() -> list[Camera]:
    return ring_of_cameras(6, LENS, centre=(0.0, 0.0, 1.0), radius_m=3.5, height_m=2.5, aim_height_m=0.8)


Recording = dict[str, list[np.ndarray]]


def _recordings(truth: list[Camera], frames: int, seed: int) -> tuple[Recording, Recording]:
    lframe = still_markers(truth, LFrame().points, 360, noise_px=NOISE_PX, seed=seed)
    wand = wand_wave(
        truth, Wand().offsets, frames, centre=(0.0, 0.0, 1.1), spread=(1.0, 1.0, 0.8), noise_px=NOISE_PX, seed=seed
    )
    return lframe, wand


def test_lframe_labelling_survives_shuffling() -> None:
    camera = _truth()[0]
    pixels, _ = camera.project(LFrame().points)
    labelled = label_lframe(pixels[[3, 1, 0, 2]])
    assert labelled is not None
    assert np.allclose(labelled, pixels)
    assert label_lframe(pixels[:3]) is None


def test_pnp_from_the_lframe_is_close() -> None:
    camera = _truth()[1]
    pixels, _ = camera.project(LFrame().points)
    found = solve_pnp(LENS, LFrame().points, pixels, camera.name)
    assert np.allclose(found.centre, camera.centre, atol=1e-6)


@pytest.mark.slow
def test_wand_wave_recovers_every_pose() -> None:
    truth = _truth()
    lframe_blobs, wand_blobs = _recordings(truth, 300, seed=7)
    unposed = [Camera(c.name, c.intrinsics, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) for c in truth]
    result = calibrate(unposed, lframe_blobs, wand_blobs)
    assert result.wand_frames > 250
    for found, true in zip(result.cameras, truth, strict=True):
        position_error = np.linalg.norm(found.centre - true.centre)
        angle_error = np.degrees(Rotation.from_matrix(found.rotation @ true.rotation.T).magnitude())
        assert position_error < 0.001, (found.name, position_error)
        assert angle_error < 0.05, (found.name, angle_error)
        assert result.rms_px[found.name] < 2 * NOISE_PX


def test_calibration_file_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "rig.toml"
    cameras = _truth()
    save_calibration(path, cameras, {"cam1": 0.05})
    loaded = load_calibration(path)
    assert [c.name for c in loaded] == [c.name for c in cameras]
    for a, b in zip(loaded, cameras, strict=True):
        assert a.intrinsics == b.intrinsics
        assert np.allclose(a.rotation, b.rotation)
        assert np.allclose(a.centre, b.centre)
    assert not list(tmp_path.glob("*.part"))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("not = [toml", "not TOML"),
        ("title = 'x'", r"no \[\[camera\]\] tables"),
        (
            "[[camera]]\nname = 'a'\nwidth = 640\nheight = 480\nfx = 1\nfy = 1\ncx = 1\ncy = 1\n"
            "distortion = [0, 0, 0]\nrotvec = [0, 0, 0]\ntranslation = [0, 0, 0]",
            "distortion must be a list of 5",
        ),
        (
            "[[camera]]\nname = 'a'\nwidth = 640\nheight = 480\nfx = 'x'\nfy = 1\ncx = 1\ncy = 1\n"
            "distortion = [0, 0, 0, 0, 0]",
            "fx must be a number",
        ),
    ],
)
def test_bad_calibration_files_name_the_problem(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(FormatError, match=message) as caught:
        load_calibration(path)
    assert str(path) in str(caught.value)


def _write_csv(path: Path, recording: Recording) -> None:
    lines = ["frame,camera,u,v"]
    for name, frames in recording.items():
        for index, blobs in enumerate(frames):
            lines += [f"{index},{name},{float(u)!r},{float(v)!r}" for u, v in blobs]
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.slow
def test_capd_calibrate_from_csv_recordings(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth = _truth()
    lframe, wand = _recordings(truth, 200, seed=3)
    save_calibration(tmp_path / "lenses.toml", truth)  # only names and intrinsics are read
    _write_csv(tmp_path / "lframe.csv", lframe)
    _write_csv(tmp_path / "wand.csv", wand)
    out = tmp_path / "studio.toml"
    argv = ["calibrate", "--cameras", str(tmp_path / "lenses.toml"), "--lframe", str(tmp_path / "lframe.csv"),
            "--wand", str(tmp_path / "wand.csv"), "-o", str(out)]  # fmt: skip
    assert main(argv) == 0
    assert "6 cameras from" in capsys.readouterr().out
    for found, true in zip(load_calibration(out), truth, strict=True):
        assert np.linalg.norm(found.centre - true.centre) < 0.002
    assert main(argv) == 2  # never replaces a file without --force
    assert "exists" in capsys.readouterr().err
    (tmp_path / "wand.csv").write_text("frame,camera,u,v\n0,cam1,12.5\n")
    assert main([*argv, "--force"]) == 2
    assert "wand.csv: line 2" in capsys.readouterr().err


def test_capd_calibrate_a_simulated_studio(tmp_path: Path) -> None:
    out = tmp_path / "sim.toml"
    assert main(["calibrate", "--simulate", "wiimote", "--frames", "300", "-o", str(out)]) == 0
    from capd.simulators.wiimote import remotes  # noqa: PLC0415 - the simulator only in this test

    for found, true in zip(load_calibration(out), remotes(3), strict=True):
        assert np.linalg.norm(found.centre - true.centre) < 0.005

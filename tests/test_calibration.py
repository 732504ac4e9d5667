"""Tests of calibration: L-frame pose, wand wave bundle adjustment, and calibration files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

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
from capd.simulators.volume import ring_of_cameras

LENS = Intrinsics(640, 480, 600.0, 600.0, 319.5, 239.5, (-0.1, 0.02, 0.0005, -0.0004, 0.0))
NOISE_PX = 0.08


def _truth() -> list[Camera]:
    return ring_of_cameras(6, LENS, centre=(0.0, 0.0, 1.0), radius_m=3.5, height_m=2.5, aim_height_m=0.8)


def _seen(camera: Camera, points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    pixels, in_front = camera.project(points)
    keep = in_front & camera.intrinsics.inside(pixels, margin=2.0)
    return pixels[keep] + rng.normal(0.0, NOISE_PX, (int(keep.sum()), 2))  # type: ignore[no-any-return]


Recording = dict[str, list[np.ndarray]]


def _recordings(truth: list[Camera], frames: int, seed: int) -> tuple[Recording, Recording]:
    rng = np.random.default_rng(seed)
    lframe = LFrame().points
    lframe_blobs = {c.name: [rng.permutation(_seen(c, lframe, rng)) for _ in range(360)] for c in truth}
    wand = Wand()
    offsets = np.asarray(wand.offsets)
    wand_blobs: dict[str, list[np.ndarray]] = {c.name: [] for c in truth}
    for _ in range(frames):
        centre = rng.uniform([-1.0, -1.0, 0.3], [1.0, 1.0, 1.9])
        direction = Rotation.random(random_state=rng.integers(1 << 30)).apply([1.0, 0.0, 0.0])
        points = centre + (offsets - offsets.mean())[:, None] * direction
        for camera in truth:
            wand_blobs[camera.name].append(rng.permutation(_seen(camera, points, rng)))
    return lframe_blobs, wand_blobs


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

"""Bad input to an optical rig: a calibration that does not match, a camera unplugged and back,
a camera flooded with blobs. Each gives a clear message, the rig keeps running on the cameras it
has, and the assembler's counters say what happened."""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from capd.clock import FakeClock
from capd.drivers.lifecycle import DeviceStatus
from capd.drivers.trackir.driver import FAMILY
from capd.errors import ConfigError
from capd.frame import Frame
from capd.optical.assembler import OpticalAssembler, OpticalOptions, for_rig
from capd.optical.calibration import save_calibration
from capd.simulators.trackir import TrackIRCamera, volume_for
from capd.simulators.volume import Volume

TAKE = "c3d/cmu_85_02.c3d"
LATE_INSTANTS = 6  # more than the assembler waits for a camera behind the others


class Studio:
    """Six simulated cameras, their drivers and an optical assembler, driven frame by frame."""

    def __init__(self, volume: Volume, assembler: OpticalAssembler) -> None:
        clock = FakeClock()
        self.volume = volume
        self.assembler = assembler
        self.cameras = [TrackIRCamera(volume, i, clock, serial=f"S{i}") for i in range(len(volume.cameras))]
        self.drivers = [FAMILY.build(c.name, FAMILY.options(), clock) for c in volume.cameras]
        self.status = DeviceStatus("studio", "trackir", "memory")

    def frame(
        self, k: int, skip: frozenset[int] = frozenset(), flood: int | None = None, late: int | None = None
    ) -> list[Frame]:
        """The frames made once every camera has sent its exposure ``k``; camera ``late`` sends
        the exposure of six instants before instead (its reader lags behind)."""
        t_ns = round(k * 1e9 / 120)
        frames: list[Frame] = []
        for i, camera in enumerate(self.cameras):
            if i in skip or (i == late and k < LATE_INSTANTS):
                continue
            camera.flood = 400 if i == flood else 0
            exposure_ns = round((k - LATE_INSTANTS) * 1e9 / 120) if i == late else t_ns
            readings = self.drivers[i].decode(camera.frame_at(exposure_ns), t_ns, self.status)
            frames += self.assembler.add(self.volume.cameras[i].name, readings)
        return frames

    def error_mm(self, frame: Frame) -> float:
        truth, _ = self.volume.paths.at(frame.t_host_ns / 1e9)
        count = len(truth)
        valid = frame.valid[:count]
        return float(np.median(np.linalg.norm(frame.positions[:count][valid] - truth[valid], axis=1)) * 1000)


@pytest.fixture(scope="module")
def volume(shared_data: Path) -> Volume:
    return volume_for({"take": str(shared_data / "c3d" / "cmu_85_02.c3d")})  # one C3D read for the module


def _studio(
    volume: Volume, folder: Path, take: Path, calibrated: list[int] | None = None, size: tuple[int, int] | None = None
) -> Studio:
    cameras = [c for i, c in enumerate(volume.cameras) if calibrated is None or i in calibrated]
    if size is not None:
        cameras = [replace(c, intrinsics=replace(c.intrinsics, width=size[0], height=size[1])) for c in cameras]
    save_calibration(folder / "cal.toml", cameras)
    options = OpticalOptions(calibration=str(folder / "cal.toml"), start_pose=str(take))
    assembler = for_rig(options, [(c.name, [0]) for c in volume.cameras], "studio")
    return Studio(volume, assembler)


@pytest.mark.slow
def test_a_camera_missing_from_the_calibration_is_left_out(
    volume: Volume, tmp_path: Path, shared_data: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING, "capd.optical"):
        studio = _studio(volume, tmp_path, shared_data / TAKE, calibrated=[0, 1, 2, 3, 4])
        frames = [f for k in range(60) for f in studio.frame(k)]
    assert "has no camera cam6" in caplog.text
    assert len(frames) == 60
    assert studio.assembler.status()["uncalibrated_exposures"] == {"cam6": 60}
    assert studio.error_mm(frames[-1]) < 1.0


def test_a_calibration_of_none_of_the_rigs_cameras_is_refused(
    volume: Volume, tmp_path: Path, shared_data: Path
) -> None:
    save_calibration(tmp_path / "other.toml", volume.cameras[:1])
    options = OpticalOptions(calibration=str(tmp_path / "other.toml"), start_pose=str(shared_data / TAKE))
    with pytest.raises(ConfigError) as caught:
        for_rig(options, [(f"door{i}", [0]) for i in range(3)], "studio")
    message = "\n".join(caught.value.lines())
    assert "other.toml calibrates 0 of the rig's cameras (door0, door1, door2; the file has cam1)" in message
    (tmp_path / "broken.toml").write_text("[[camera]]\nname = 3\n")
    with pytest.raises(ConfigError, match=r"broken\.toml: camera 1: name must be a non-empty string"):
        for_rig(replace(options, calibration=str(tmp_path / "broken.toml")), [("cam1", [0])], "studio")


def test_a_calibration_for_another_sensor_size_is_reported(
    volume: Volume, tmp_path: Path, shared_data: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING, "capd.optical"):
        studio = _studio(volume, tmp_path, shared_data / TAKE, size=(320, 240))
        for k in range(5):
            studio.frame(k)
    assert "reports blobs outside its calibrated 320x240 image" in caplog.text
    assert all(c["outside"] > 0 for c in studio.assembler.status()["cameras"].values())


@pytest.mark.slow
def test_an_unplugged_camera_is_waited_for_no_longer_and_joins_again(
    volume: Volume, tmp_path: Path, shared_data: Path, caplog: pytest.LogCaptureFixture
) -> None:
    studio = _studio(volume, tmp_path, shared_data / TAKE)
    for k in range(40):
        assert len(studio.frame(k)) == 1
    with caplog.at_level(logging.INFO, "capd.optical"):
        gone = [f for k in range(40, 120) for f in studio.frame(k, skip=frozenset({2}))]
        back = [f for k in range(120, 160) for f in studio.frame(k)]
    assert "camera cam3 sent nothing for 0.25 s; the rig goes on without it" in caplog.text
    assert "camera cam3 is back" in caplog.text
    assert len(gone) >= 75  # a few frames wait for it, then the rig goes on without it
    assert all(studio.error_mm(f) < 1.5 for f in gone[-40:])
    status = studio.assembler.status()
    assert status["cameras"]["cam3"]["dropouts"] == 1
    assert status["cameras"]["cam3"]["missing"] >= 75
    assert "cam3" in status["cameras_waited_for"]
    assert len(back) >= 39
    assert studio.error_mm(back[-1]) < 1.0


@pytest.mark.slow
def test_a_flooded_camera_is_left_out_while_it_floods(
    volume: Volume, tmp_path: Path, shared_data: Path, caplog: pytest.LogCaptureFixture
) -> None:
    studio = _studio(volume, tmp_path, shared_data / TAKE)
    for k in range(30):
        studio.frame(k)
    with caplog.at_level(logging.WARNING, "capd.optical"):
        flooded = [f for k in range(30, 90) for f in studio.frame(k, flood=4)]
    assert "camera cam5 sees" in caplog.text and "a reflection or sunlight?" in caplog.text
    assert len(flooded) == 60
    assert studio.assembler.status()["cameras"]["cam5"]["flooded"] == 60
    assert studio.status.extra["flooded"] == 60  # the driver counts it too
    assert all(studio.error_mm(f) < 1.5 for f in flooded)


@pytest.mark.slow
def test_a_camera_always_late_is_left_out_of_its_frames_and_the_labels_are_found(
    volume: Volume, tmp_path: Path, shared_data: Path
) -> None:
    studio = _studio(volume, tmp_path, shared_data / TAKE)
    frames = [f for k in range(60) for f in studio.frame(k, late=2)]
    status = studio.assembler.status()
    assert status["frames_partial"] == len(frames) >= 50
    assert status["cameras"]["cam3"]["late"] >= 50
    assert status["acquisitions"] == 1  # from a frame without it: no frame has every camera
    assert all(f.valid[:41].sum() >= 35 and studio.error_mm(f) < 1.0 for f in frames[10:])

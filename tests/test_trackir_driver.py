"""The TrackIR driver against the simulated camera, through pyusb and capd's USB link on a fake backend."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from capd.clock import FakeClock
from capd.drivers.lifecycle import DeviceRunner, DeviceState
from capd.drivers.links.usb import UsbBulkLink
from capd.drivers.trackir import protocol as tir
from capd.drivers.trackir.driver import FAMILY, TrackIROptions
from capd.frame import CameraExposure
from capd.simulators.fakeusb import FakeUsbBackend
from capd.simulators.trackir import TrackIRCamera, volume_for
from capd.simulators.volume import Volume


class RecordingCamera(TrackIRCamera):
    def __init__(
        self, volume: Volume, index: int, clock: FakeClock, *, firmware: bool = True, **kwargs: object
    ) -> None:
        super().__init__(volume, index, clock, **kwargs)  # type: ignore[arg-type]
        self.firmware = firmware
        self.received: list[bytes] = []

    def on_write(self, endpoint: int, data: bytes) -> None:
        self.received.append(data)
        if data == tir.GET_STATUS and not self.firmware:
            self.send(tir.EP_IN, tir.encode_status(tir.Status(False, 0, 0)))
            return
        super().on_write(endpoint, data)


@pytest.fixture(scope="module")
def volume(shared_data: Path) -> Volume:
    return volume_for({"take": str(shared_data / "c3d" / "cmu_85_02.c3d")})  # one C3D read for the module


def _rig(
    clock: FakeClock, volume: Volume, product: int = 0x0157, *, firmware: bool = True, flood: int = 0
) -> tuple[RecordingCamera, DeviceRunner]:
    model = RecordingCamera(volume, 1, clock, serial="SIM0002", firmware=firmware, flood=flood)
    model.product = product
    link = UsbBulkLink(tir.VENDOR, product, ep_in=tir.EP_IN, ep_out=tir.EP_OUT_TIR4_TIR5, serial="SIM0002",
                       backend=FakeUsbBackend([model]))  # fmt: skip
    return model, DeviceRunner(FAMILY.build("cam2", TrackIROptions(), clock), link, clock)


def _run(model: TrackIRCamera, runner: DeviceRunner, steps: int) -> list[CameraExposure]:
    exposures: list[CameraExposure] = []
    for _ in range(steps):
        if runner.state is DeviceState.STREAMING:
            model.serve_once()
        exposures += [r for r in runner.step() if isinstance(r, CameraExposure)]
        while model.pending(tir.EP_IN) and runner.state is DeviceState.STREAMING:
            exposures += [r for r in runner.step() if isinstance(r, CameraExposure)]
    return exposures


def test_start_sequence(fake_clock: FakeClock, volume: Volume) -> None:
    model, runner = _rig(fake_clock, volume)
    _run(model, runner, 3)
    assert runner.state is DeviceState.STREAMING
    assert model.received[:3] == [tir.VIDEO_OFF, tir.GET_STATUS, tir.CONFIG_RELOAD]
    assert model.received[-3:] == [tir.leds_command(0x80, 0x80), tir.FIFO_FLUSH, tir.VIDEO_ON]
    assert model.video
    assert runner.status.model == "TrackIR 5"
    assert runner.status.extra["firmware_checksum"] == "5a3c"


def test_frames_become_exposures_with_sub_pixel_blobs(fake_clock: FakeClock, volume: Volume) -> None:
    model, runner = _rig(fake_clock, volume)
    exposures = _run(model, runner, 40)
    assert len(exposures) >= 35
    last = exposures[-1]
    camera = volume.cameras[1]
    points, exists = volume.paths.at(round(last.t_host_ns * 120 / 1e9) / 120)
    pixels, _, seen = volume.visible(camera, points, exists)
    separate = [i for i in np.flatnonzero(seen)
                if np.all(np.linalg.norm(pixels[seen] - pixels[i], axis=1)[np.flatnonzero(seen) != i] > 8)]  # fmt: skip
    found = last.blobs[:, :2]
    errors = [np.min(np.linalg.norm(found - pixels[i], axis=1)) for i in separate]
    assert len(separate) > 10
    assert np.median(errors) < 0.1
    assert runner.status.extra["frames_lost"] == 0


def test_a_camera_without_firmware_is_refused_with_the_reason(fake_clock: FakeClock, volume: Volume) -> None:
    model, runner = _rig(fake_clock, volume, firmware=False)
    _run(model, runner, 3)
    assert runner.state is DeviceState.BACKOFF
    assert "no firmware loaded" in (runner.status.last_error or "")
    assert tir.VIDEO_ON not in model.received


def test_tir5_v3_is_refused(fake_clock: FakeClock, volume: Volume) -> None:
    model, runner = _rig(fake_clock, volume, product=0x0159)
    _run(model, runner, 3)
    assert "v3" in (runner.status.last_error or "")


def test_a_flood_of_blobs_is_counted(fake_clock: FakeClock, volume: Volume) -> None:
    model, runner = _rig(fake_clock, volume, flood=300)
    exposures = _run(model, runner, 10)
    assert exposures
    assert runner.status.extra["flooded"] == len(exposures)
    assert "blobs in one frame" in (runner.status.last_error or "")

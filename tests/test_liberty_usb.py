"""A Polhemus USB unit (Liberty HS, Patriot HS) through the usb:// link on the fake pyusb backend."""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator

import pytest

from capd import quat
from capd.clock import MonotonicClock
from capd.drivers.liberty import protocol as lp
from capd.drivers.liberty.driver import LibertyDriver, LibertyOptions
from capd.drivers.lifecycle import Backoff, DeviceRunner, DeviceState
from capd.drivers.links import open_link
from capd.drivers.links.usb import UsbBulkLink, list_usb_devices, register_backend, unregister_backend
from capd.simulators import SimulatedDevice
from capd.simulators.fakeusb import FakeUsbBackend, SerialModelUsbDevice
from capd.simulators.liberty import LibertyModel, start_family
from tests.units import read_samples

WAIT_S = 10.0


@pytest.fixture
def served() -> Iterator[SimulatedDevice]:
    device = start_family("liberty", {"usb": "1", "sensors": "4"}, MonotonicClock())
    stop = threading.Event()
    assert device.serve is not None
    thread = threading.Thread(target=device.serve, args=(stop,), name="test-usb-sim")
    thread.start()
    yield device
    stop.set()
    thread.join(5)
    device.close()


def usb_device(device: SimulatedDevice) -> SerialModelUsbDevice:
    link = device.link
    assert isinstance(link, UsbBulkLink)
    backend = link.backend
    assert isinstance(backend, FakeUsbBackend)
    found = backend.devices[0]
    assert isinstance(found, SerialModelUsbDevice)
    return found


def test_a_liberty_hs_streams_every_sensor_at_240_hz_over_usb(served: SimulatedDevice) -> None:
    clock = MonotonicClock()
    runner = DeviceRunner(LibertyDriver("hs", LibertyOptions(), clock), served.link, clock, Backoff(0.05, 0.2))
    model = usb_device(served).model
    assert isinstance(model, LibertyModel)
    try:
        samples = read_samples(runner, 4 * 240)
    finally:
        runner.close()
    for sample in samples:
        assert sample.device_seq is not None
        truth = model.pose_at(sample.channel, model.cycle_start_ns(sample.device_seq))
        assert math.dist(sample.position, truth.position) < 1e-6
        assert sample.orientation is not None
        assert quat.angle_between_degrees(sample.orientation, truth.orientation) < 2e-3
    sensor_3 = [s.device_seq for s in samples if s.channel == 3]
    assert sensor_3[-1] - sensor_3[0] == len(sensor_3) - 1  # type: ignore[operator]  # no cycle lost
    assert model.cycles_dropped == 0
    assert runner.status.model is not None and runner.status.model.startswith("Liberty")


def test_the_usb_cable_pulled_and_plugged_back(served: SimulatedDevice) -> None:
    clock = MonotonicClock()
    runner = DeviceRunner(LibertyDriver("hs", LibertyOptions(), clock), served.link, clock, Backoff(0.05, 0.2))
    device = usb_device(served)
    try:
        read_samples(runner, 40)
        device.unplug()
        deadline = clock.now_ns() + WAIT_S * 1e9
        while runner.state is not DeviceState.BACKOFF and clock.now_ns() < deadline:
            runner.step()
        assert runner.state is DeviceState.BACKOFF
        assert "device gone" in (runner.status.last_error or "")
        device.plug()
        read_samples(runner, 40)
        assert runner.status.state.value == "streaming"  # (the property's narrowing above misleads mypy)
        assert runner.status.reopens >= 1
    finally:
        runner.close()


def test_the_fake_backend_shows_the_unit_as_after_its_firmware_download(served: SimulatedDevice) -> None:
    link = served.link
    assert isinstance(link, UsbBulkLink)
    (info,) = list_usb_devices({lp.USB_VENDOR}, link.backend)
    assert info.product == 0xFF20
    assert info.product not in lp.USB_NEEDS_FIRMWARE
    assert lp.USB_PRODUCTS[info.product] == "Liberty HS"
    register_backend("test-liberty-usb", link.backend)
    try:
        url = f"usb://0F44:FF20/{info.serial}?ep_in=0x88&ep_out=0x04&backend=test-liberty-usb"
        again = open_link(url)
        assert isinstance(again, UsbBulkLink)
        assert again.serial == info.serial
    finally:
        unregister_backend("test-liberty-usb")

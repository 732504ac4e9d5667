"""``capd devices``: the listing, and ``--probe`` against every simulated family on a real pty."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from capd.clock import MonotonicClock
from capd.commands.devices import probe
from capd.drivers.links.ports import list_hid_devices
from capd.drivers.links.serial import by_id_names
from capd.simulators.fastrak import FastrakModel
from capd.simulators.flock import FlockModel
from capd.simulators.isotrak import IsotrakModel
from capd.simulators.liberty import LibertyModel
from capd.simulators.pty import SerialModel
from tests.units import ServedUnit

CAPD = [sys.executable, "-m", "capd"]


@pytest.fixture
def serve(tmp_path: Path) -> Iterator[Callable[[SerialModel], ServedUnit]]:
    started: list[ServedUnit] = []

    def start(model: SerialModel) -> ServedUnit:
        served = ServedUnit(model, tmp_path / f"unit{len(started)}")
        started.append(served)
        return served

    yield start
    for served in started:
        served.close()


@pytest.mark.parametrize(
    ("model", "family", "model_text"),
    [
        (FlockModel(birds=2), "flock", "6DFOB, revision 3.67"),
        (LibertyModel(sensors=4), "liberty", "Liberty 240/16"),
        (LibertyModel("patriot", sensors=2), "patriot", "Patriot"),
        (FastrakModel(stations=2), "fastrak", "capd FASTRAK simulator"),
    ],
    ids=["flock", "liberty", "patriot", "fastrak"],
)
def test_probe_names_the_family_and_model_and_leaves_the_unit_as_found(
    serve: Callable[[SerialModel], ServedUnit], model: SerialModel, family: str, model_text: str
) -> None:
    served = serve(model)
    before = {
        k: v
        for k, v in vars(model).items()
        if k in ("continuous", "binary", "metric", "streaming", "report_every", "group_mode", "formats", "lists")
    }
    found, _ = probe(str(served.server.link_path), seconds=0.3)
    assert found is not None
    assert (found.family, found.baud) == (family, 115200)
    assert model_text in found.model
    after = {k: v for k, v in vars(model).items() if k in before}
    assert after == before


@pytest.mark.slow
def test_probe_walks_the_rates_until_the_unit_answers(serve: Callable[[SerialModel], ServedUnit]) -> None:
    served = serve(IsotrakModel(baud=9600))
    found, _ = probe(str(served.server.link_path), (115200, 9600), seconds=0.3)
    assert found is not None
    assert (found.family, found.baud, found.model) == ("isotrak", 9600, "Isotrak II, version 2.0")


def test_a_flock_at_another_rate_is_found_after_the_noise_of_the_rates_before(
    serve: Callable[[SerialModel], ServedUnit],
) -> None:
    served = serve(FlockModel(birds=3, baud=38400))
    found, _ = probe(str(served.server.link_path), (115200, 38400), seconds=0.3)
    assert found is not None
    assert (found.family, found.baud) == ("flock", 38400)


def test_a_streaming_liberty_is_identified_and_keeps_streaming(serve: Callable[[SerialModel], ServedUnit]) -> None:
    model = LibertyModel(sensors=2)
    model.receive(b"F1\rC\r", MonotonicClock().now_ns())
    served = serve(model)
    found, _ = probe(str(served.server.link_path), (115200,), seconds=0.3)
    assert found is not None and found.family == "liberty"
    assert model.continuous and model.binary


@pytest.mark.slow
def test_a_silent_port_gets_a_clear_no(tmp_path: Path) -> None:
    master, slave = os.openpty()
    try:
        result = subprocess.run(
            [*CAPD, "devices", "--probe", os.ttyname(slave), "--baud", "9600", "--timeout", "0.1"],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
    finally:
        os.close(master)
        os.close(slave)
    assert result.returncode == 1
    assert "no tracker answered at 9600 baud" in result.stdout


def test_the_listing_runs_and_names_its_sections() -> None:
    result = subprocess.run([*CAPD, "devices"], capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 0, result.stderr
    for heading in ("serial ports:", "USB trackers:", "HID trackers:"):
        assert heading in result.stdout


def test_by_id_names_follow_the_udev_symlinks(tmp_path: Path) -> None:
    device = tmp_path / "ttyUSB7"
    device.write_text("")
    by_id = tmp_path / "by-id"
    by_id.mkdir()
    (by_id / "usb-FTDI_FT232R_A900abcd-if00-port0").symlink_to(device)
    assert by_id_names(by_id) == {str(device): [str(by_id / "usb-FTDI_FT232R_A900abcd-if00-port0")]}
    assert by_id_names(tmp_path / "absent") == {}


def test_hid_listing_keeps_tracker_vendors_only() -> None:
    devices = [
        {
            "vendor_id": 0x057E,
            "product_id": 0x0306,
            "path": b"/dev/hidraw3",
            "serial_number": "",
            "product_string": "RVL-CNT-01",
        },
        {
            "vendor_id": 0x046D,
            "product_id": 0xC52B,
            "path": b"/dev/hidraw0",
            "serial_number": "",
            "product_string": "mouse",
        },
    ]
    (wii,) = list_hid_devices({0x057E}, lambda: devices)
    assert (wii.vendor, wii.product, wii.path, wii.product_name, wii.serial) == (
        0x057E,
        0x0306,
        "/dev/hidraw3",
        "RVL-CNT-01",
        None,
    )

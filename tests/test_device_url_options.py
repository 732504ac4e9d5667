"""Driver options in a ``--device`` URL's query: ``--device flock=serial://PATH?birds=3``."""

from __future__ import annotations

from pathlib import Path

import pytest

from capd.clock import MonotonicClock
from capd.config import config_with_overrides
from capd.drivers.fastrak.driver import FastrakOptions
from capd.drivers.url_options import split_driver_options
from capd.errors import ConfigError
from capd.simulators.flock import FlockModel
from tests.units import ServedUnit, pty_runner, read_and_close


def test_option_keys_leave_the_url_typed_and_link_keys_stay() -> None:
    url, options = split_driver_options("serial:///dev/ttyUSB0?stations=1,2&poll_hz=60&baud=9600", FastrakOptions)
    assert url == "serial:///dev/ttyUSB0?baud=9600"
    assert options == {"stations": [1, 2], "poll_hz": 60.0}
    assert split_driver_options("sim://fastrak?stations=2", FastrakOptions) == ("sim://fastrak?stations=2", {})


def test_a_wrong_option_in_the_url_is_reported_with_its_key() -> None:
    with pytest.raises(ConfigError, match="mode"):
        config_with_overrides({}, "--device", ["fastrak=serial:///dev/ttyS0?mode=sometimes"], [])


@pytest.mark.pty
def test_a_flock_of_three_served_by_capd_sim_is_read_as_three_birds(tmp_path: Path) -> None:
    """The issue's case: ``capd sim flock --sensors 3`` read with ``--device``, once one bird."""
    model = FlockModel(birds=3)
    model.set_origin(MonotonicClock().now_ns())
    unit = ServedUnit(model, tmp_path / "flock0")
    try:
        config = config_with_overrides({}, "--device", [f"flock=serial://{unit.path}?birds=3"], [])
        (device,) = config.devices
        driver = device.family.build(device.name, device.options, MonotonicClock())
        samples = read_and_close(pty_runner(driver, unit.path, model.baud), 60)
    finally:
        unit.close()
    assert device.link == f"serial://{unit.path}"
    assert {s.channel for s in samples} == {1, 2, 3}

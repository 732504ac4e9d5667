"""capd's zeroconf announcement names the rig's LSL stream beside its OSC stream."""

from __future__ import annotations

from typing import cast

from zeroconf import ServiceStateChange

from capd.clock import FakeClock
from capd.discovery import Discovery
from capd.outputs.lsl import LslOutlet, LslOutputOptions
from capd.outputs.osc import OscOptions, OscOutput
from capd.pipeline import Pipeline
from capd.sections import DiscoveryOptions
from tests.test_discovery import LAYOUT, PREFIX, Browser, RigStub, browser  # noqa: F401 - the fixture


def test_the_osc_stream_names_the_lsl_stream_of_the_same_rig(browser: Browser, fake_clock: FakeClock) -> None:  # noqa: F811
    osc = OscOutput(OscOptions(destinations=["127.0.0.1:9000"]), LAYOUT, fake_clock)
    osc.open()
    lsl = LslOutlet(LslOutputOptions(name="stage-body", source_id="capd:studio-a:stage"), LAYOUT, fake_clock)
    service = Discovery(DiscoveryOptions(name=f"{PREFIX}-lsl"), cast(Pipeline, RigStub([osc, lsl], 120.0)))
    try:
        service.sync()
        name = browser.wait_for(ServiceStateChange.Added, f"{PREFIX}-lsl")
        properties = browser.properties(name)
    finally:
        service.close()
        osc.close()
    assert properties["lsl"] == "stage-body/capd:studio-a:stage"
    assert properties["schema"] == "capd"

"""The services a running daemon has beside its outputs, from the config's sections; no service code.

``build_services`` reads ``[control]`` (the OSC control port), ``[http]`` (the HTTP API) and
``[discovery]`` (mDNS announcement of the outputs): objects shaped like outputs (open, worker,
status, close) that the pipeline opens, runs on threads of their own and closes beside its outputs.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from capd.control import Controller, ControlOptions, Service
from capd.control.http import HttpApi, HttpOptions
from capd.control.osc import OscControl
from capd.discovery import Discovery, DiscoveryOptions
from capd.takes.writer import default_takes_folder

if TYPE_CHECKING:
    from capd.pipeline import Pipeline


def build_services(pipeline: Pipeline) -> list[Service]:
    """The services the config asks for: OSC control, HTTP API, discovery, in that order."""
    config = pipeline.config
    control: ControlOptions = config.section("control")
    http: HttpOptions = config.section("http")
    discovery: DiscoveryOptions = config.section("discovery")
    folder = Path(control.takes_folder).expanduser() if control.takes_folder else default_takes_folder()
    controller = Controller(pipeline, folder)
    services: list[Service] = []
    if control.enabled:
        services.append(OscControl(control, controller))
    if http.enabled:
        services.append(HttpApi(http, controller))
    if discovery.enabled:
        services.append(Discovery(discovery, pipeline))
    return services

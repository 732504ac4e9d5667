"""The Patriot's ``sim://`` registry entry: the Liberty simulator serving a Patriot; nothing else."""

from __future__ import annotations

from collections.abc import Mapping

from capd.clock import Clock
from capd.simulators import SimulatedDevice
from capd.simulators.liberty import LibertyModel, family_model, start_family


def model_from_params(params: Mapping[str, str]) -> LibertyModel:
    return family_model("patriot", params)


def start(params: Mapping[str, str], clock: Clock) -> SimulatedDevice:
    """Serve a simulated Patriot (``sim://patriot``, ``capd sim patriot``)."""
    return start_family("patriot", params, clock)

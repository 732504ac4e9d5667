"""Simulated devices built on the drivers' protocol modules; the registry of ``sim://`` models.

``SIMULATORS`` maps a family name to the module exposing ``start(params, clock) ->
SimulatedDevice``: the driver's end of the link (unopened) and the device's serving loop, which
the pipeline runs on a thread of its own (the simulator itself starts none).
"""

from __future__ import annotations

import importlib
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol

from capd.clock import Clock
from capd.drivers.links import Link

# The folder is the package capd.simulators (capd/simulators links to it). Imported by its folder's name from a
# checkout, it would be a second copy with registries of its own, so that name is refused.
if __name__ != "capd.simulators":
    raise ImportError(f"import capd.simulators, not {__name__}: simulators/ is part of the capd package")


@dataclass
class SimulatedDevice:
    """A running simulated unit: where the driver connects and the loop that serves it."""

    link: Link
    serve: Callable[[threading.Event], None] | None
    close: Callable[[], None]
    path: str = ""  # where a host opens the unit (its pty or symlink); empty for in-memory units


class Starter(Protocol):
    def __call__(self, params: Mapping[str, str], clock: Clock) -> SimulatedDevice: ...


SIMULATORS: dict[str, str] = {
    "fastrak": "capd.simulators.fastrak",
    "liberty": "capd.simulators.liberty",
    "patriot": "capd.simulators.patriot",
    "isotrak": "capd.simulators.isotrak",
    "flock": "capd.simulators.flock",
    "trackir": "capd.simulators.trackir",
    "wiimote": "capd.simulators.wiimote",
}


def starter(family: str) -> Starter | None:
    """The ``start`` function of ``family``'s simulator, or None when capd has none."""
    module = SIMULATORS.get(family)
    if module is None:
        return None
    start: Starter = importlib.import_module(module).start
    return start

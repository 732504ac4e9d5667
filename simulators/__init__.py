"""Simulated devices built on the drivers' protocol modules; the registry of ``sim://`` models.

A family's record (``capd.drivers.FAMILIES``) names its simulator module, which exposes
``start(params, clock) -> SimulatedDevice``: the driver's end of the link (unopened) and the
device's serving loop, which the pipeline runs on a thread of its own (the simulator itself starts
none). A serial unit's module also exposes ``model_from_params(params)``, the unit alone, which the
conformance suite pairs with the driver in memory.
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


class SteppedUnit(Protocol):
    """A packet unit (USB, HID) a test steps by hand on a fake clock instead of serving it on a thread."""

    def serve_once(self, stop: threading.Event | None = None) -> None:
        """Wait (on the unit's clock) for its next report and send it."""
        ...

    def has_output(self) -> bool:
        """Whether a report is waiting for the host to read."""
        ...

    def unplug(self) -> None: ...

    def plug(self) -> None: ...


@dataclass
class SimulatedDevice:
    """A running simulated unit: where the driver connects and the loop that serves it."""

    link: Link
    serve: Callable[[threading.Event], None] | None
    close: Callable[[], None]
    path: str = ""  # where a host opens the unit (its pty or symlink); empty for in-memory units
    unit: SteppedUnit | None = None  # a packet unit, for stepping it by hand (the conformance suite)


class Starter(Protocol):
    def __call__(self, params: Mapping[str, str], clock: Clock) -> SimulatedDevice: ...


def starter(family: str) -> Starter | None:
    """The ``start`` function of ``family``'s simulator, or None when capd has none."""
    from capd.drivers import family as family_record  # noqa: PLC0415 - loads only the family asked for

    record = family_record(family)
    if record is None or record.simulator is None:
        return None
    start: Starter = importlib.import_module(record.simulator).start
    return start

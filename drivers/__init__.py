"""Device families: one folder each with its pure protocol module and its driver; the registry.

``FAMILIES`` maps a family name (as written in configs and on the command line) to the module
that exposes its ``FAMILY: capd.drivers.lifecycle.Family``, the family's one record (driver,
options, serial defaults, simulator, probe, USB/HID identities, conformance set-ups); modules load
only when named. A new family is its folder plus one line here: ``capd devices``, ``capd sim``,
the udev rules and ``tests/test_conformance.py`` all read the record.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # importing a family's pure protocol module must not load the lifecycle
    from capd.drivers.lifecycle import Family

# The folder is the package capd.drivers (capd/drivers links to it). Imported by its folder's name from a
# checkout, it would be a second copy with registries of its own, so that name is refused.
if __name__ != "capd.drivers":
    raise ImportError(f"import capd.drivers, not {__name__}: drivers/ is part of the capd package")

FAMILIES: dict[str, str] = {
    "fastrak": "capd.drivers.fastrak.driver",
    "liberty": "capd.drivers.liberty.driver",
    "patriot": "capd.drivers.liberty.patriot",
    "isotrak": "capd.drivers.isotrak.driver",
    "flock": "capd.drivers.flock.driver",
    "trackir": "capd.drivers.trackir.driver",
    "wiimote": "capd.drivers.wiimote.driver",
    "lsl": "capd.drivers.lsl.driver",
}


def family(name: str) -> Family | None:
    """The family called ``name``, or None when capd has no driver of that name."""
    module = FAMILIES.get(name)
    if module is None:
        return None
    found: Family = importlib.import_module(module).FAMILY
    return found


def all_families() -> list[Family]:
    """Every registered family's record (this imports every driver)."""
    return [importlib.import_module(module).FAMILY for module in FAMILIES.values()]

"""Device families: one folder each with its pure protocol module and its driver; the registry.

``FAMILIES`` maps a family name (as written in configs and on the command line) to the module
that exposes its ``FAMILY: capd.drivers.lifecycle.Family``; modules load only when named.
"""

from __future__ import annotations

import importlib

from capd.drivers.lifecycle import Family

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

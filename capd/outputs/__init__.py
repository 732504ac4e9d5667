"""Outputs: the protocol every sink follows and the registry of output kinds; no sink code.

An output is fed each finished frame by ``send``, which must never block the frame path: UDP
sends are non-blocking (the latest frame wins), and anything slower (the take writer) queues
to a bounded queue drained by its ``worker``, a loop the pipeline runs on a thread of its own.
Overflow is counted and reported in ``status``, never silent.

Output kinds are listed in ``OUTPUTS`` by module path; each module exposes ``SPEC: OutputSpec``.
The config lists outputs as ``[[output]]`` tables with ``kind`` and options.
"""

from __future__ import annotations

import importlib
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from capd.frame import Frame
from capd.rig_context import RigContext


class Output(Protocol):
    """A sink for finished frames."""

    name: str

    def open(self) -> None:
        """Bind sockets, open files; raise ``OutputError`` when that fails."""
        ...

    def send(self, frame: Frame) -> None:
        """Take one finished frame; never blocks, never raises for a consumer's trouble."""
        ...

    def worker(self) -> Callable[[threading.Event], None] | None:
        """A loop to run on a thread of its own until the event is set, or None."""
        ...

    def status(self) -> dict[str, Any]:
        """Counters for the status line, the metrics and the control interfaces."""
        ...

    def close(self) -> None:
        """Release everything; safe to call twice."""
        ...


@dataclass(frozen=True)
class OutputSpec:
    """An output kind: its options dataclass and how to build one for a rig (from its ``RigContext``)."""

    kind: str
    options: type[Any]
    build: Callable[[Any, RigContext], Output]


OUTPUTS: dict[str, str] = {
    "osc": "capd.outputs.osc",
    "take": "capd.outputs.take",
    "vmc": "capd.outputs.vmc",
    "lsl": "capd.outputs.lsl",
}


def output_spec(kind: str) -> OutputSpec | None:
    """The spec of output ``kind``, or None when capd has no such output."""
    module = OUTPUTS.get(kind)
    if module is None:
        return None
    spec: OutputSpec = importlib.import_module(module).SPEC
    return spec

"""Processing stages: the protocol every stage follows and the registry of stage kinds; no stage code.

A stage is a plain object whose ``process(frame, ring)`` takes the current frame (and the rig's
ring of earlier frames, newest last) and returns the frame, changed or not. Live stages are causal
by construction: they see only the current frame and the past. The same stage code runs offline
over a whole take, frame by frame, through ``run_offline``.

Stage kinds are listed in ``STAGES`` by module path; each module exposes ``SPEC: StageSpec``.
The pipeline config lists stages in order, each a ``[[stage]]`` table with ``kind`` and options.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

from capd.frame import Frame, RigLayout
from capd.ring import Ring


class Stage(Protocol):
    """One step of the frame path after assembly."""

    name: str

    def process(self, frame: Frame, ring: Ring) -> Frame:
        """Return ``frame`` processed; ``ring`` holds earlier frames (this one not yet pushed)."""
        ...


@dataclass(frozen=True)
class StageSpec:
    """A stage kind: its options dataclass and how to build one for a rig."""

    kind: str
    options: type[Any]
    build: Callable[[Any, RigLayout], Stage]


STAGES: dict[str, str] = {
    "fill": "capd.stages.fill",
    "angles": "capd.stages.angles",
    "smooth": "capd.stages.smooth",
}


def stage_spec(kind: str) -> StageSpec | None:
    """The spec of stage ``kind``, or None when capd has no such stage."""
    module = STAGES.get(kind)
    if module is None:
        return None
    spec: StageSpec = importlib.import_module(module).SPEC
    return spec


def run_offline(stages: Iterable[Stage], frames: Iterable[Frame], ring: Ring) -> Iterator[Frame]:
    """Run live stages over recorded frames exactly as the pipeline does, one frame at a time."""
    stage_list = list(stages)
    for recorded in frames:
        frame = recorded
        for stage in stage_list:
            frame = stage.process(frame, ring)
        ring.push(frame)
        yield frame

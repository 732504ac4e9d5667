"""Processing stages: the protocol every stage follows and the registry of stage kinds; no stage code.

A stage is a plain object built for one rig (``build(options, context)``: the rig's
``RigContext``, with its layout, rate, skeleton and ring) whose ``process(frame)`` takes the
current frame and returns it, changed or not. The ring already holds the current frame as it was
measured (the pipeline pushes it right after assembly), so a stage that needs history reads it
from the ring rather than keeping its own. Live stages are causal by construction: they see only
the current frame and the past. The same stage code runs offline over a whole take, frame by
frame, through ``run_offline``.

Stage kinds are listed in ``STAGES`` by module path; each module exposes ``SPEC: StageSpec``.
The pipeline config lists stages in order, each a ``[[stage]]`` table with ``kind`` and options.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from capd.frame import Frame
from capd.rig_context import RigContext

if TYPE_CHECKING:
    from capd.processing.fill import LiveFiller


class Stage(Protocol):
    """One step of the frame path after assembly."""

    name: str

    def process(self, frame: Frame) -> Frame:
        """Return ``frame`` processed (the rig's ring holds it already, as measured)."""
        ...


def _no_history(options: Any, rate_hz: float) -> int:
    return 0


@dataclass(frozen=True)
class StageSpec:
    """A stage kind: its options dataclass, how to build one for a rig, whether it needs the rig's
    skeleton (``[rig] sdf``), how many measured frames of history it reads from the ring, and,
    for a stage that fills gaps, how to make the rig's one live gap filler when it comes first
    (``RigContext.gap_filler``)."""

    kind: str
    options: type[Any]
    build: Callable[[Any, RigContext], Stage]
    needs_skeleton: bool = False
    history_frames: Callable[[Any, float], int] = _no_history
    gap_filler: Callable[[Any, RigContext], LiveFiller] | None = None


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


def run_offline(stages: Iterable[Stage], frames: Iterable[Frame], context: RigContext) -> Iterator[Frame]:
    """Run live stages over recorded frames exactly as the pipeline does, one frame at a time."""
    stage_list = list(stages)
    for recorded in frames:
        frame = recorded
        context.ring.push(frame)
        for stage in stage_list:
            frame = stage.process(frame)
        yield frame

"""The live smoothing stage: One Euro on positions and on sensor and joint rotations; numerics elsewhere.

Offline, zero-phase Butterworth smoothing of a whole take is ``capd.processing.filters``
(``butterworth_positions`` / ``butterworth_rotations``); it is not causal, so it is no stage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capd.errors import Problem
from capd.frame import ChannelKind, Frame
from capd.processing.filters import OneEuro
from capd.rig_context import RigContext
from capd.stages import StageSpec


@dataclass(frozen=True)
class SmoothOptions:
    """``[[stage]] kind = "smooth"``: One Euro filtering at the rig's rate (cutoffs in Hz,
    beta in 1/(m/s) or 1/(rad/s))."""

    min_cutoff_hz: float = 1.0
    beta: float = 0.5
    d_cutoff_hz: float = 1.0

    def check(self) -> list[Problem]:
        return [
            Problem(name, "must be positive") for name in ("min_cutoff_hz", "d_cutoff_hz") if getattr(self, name) <= 0
        ] + ([Problem("beta", "must not be negative")] if self.beta < 0 else [])


class SmoothStage:
    """Low-latency smoothing of positions, and of rotations of sensor and joint channels (markers have none)."""

    name = "smooth"

    def __init__(self, options: SmoothOptions, context: RigContext) -> None:
        layout = context.layout
        rotating = np.array([c.kind is not ChannelKind.MARKER for c in layout.channels], dtype=bool)
        self.filter = OneEuro(
            len(layout),
            context.rate_hz,
            min_cutoff_hz=options.min_cutoff_hz,
            beta=options.beta,
            d_cutoff_hz=options.d_cutoff_hz,
            rotating=rotating,
        )
        warm_up = Frame.empty(len(layout))  # compiles the kernel now; channels not valid leave the state alone
        self.filter.step(warm_up.positions, warm_up.rotations, warm_up.valid)

    def process(self, frame: Frame) -> Frame:
        frame.positions, frame.rotations = self.filter.step(frame.positions, frame.rotations, frame.valid)
        return frame


SPEC = StageSpec(kind="smooth", options=SmoothOptions, build=SmoothStage)

"""The live smoothing stage: One Euro on every channel's position and rotation; numerics elsewhere.

Offline, zero-phase Butterworth smoothing of a whole take is ``capd.processing.filters``
(``butterworth_positions`` / ``butterworth_rotations``); it is not causal, so it is no stage.
"""

from __future__ import annotations

from dataclasses import dataclass

from capd.errors import Problem
from capd.frame import Frame, RigLayout
from capd.processing.filters import OneEuro
from capd.ring import Ring
from capd.stages import StageSpec


@dataclass(frozen=True)
class SmoothOptions:
    """``[[stage]] kind = "smooth"``: One Euro filtering (cutoffs in Hz, beta in 1/(m/s) or 1/(rad/s))."""

    rate_hz: float = 120.0  # the rig's frame rate
    min_cutoff_hz: float = 1.0
    beta: float = 0.5
    d_cutoff_hz: float = 1.0

    def check(self) -> list[Problem]:
        return [
            Problem(name, "must be positive")
            for name in ("rate_hz", "min_cutoff_hz", "d_cutoff_hz")
            if getattr(self, name) <= 0
        ] + ([Problem("beta", "must not be negative")] if self.beta < 0 else [])


class SmoothStage:
    """Low-latency smoothing of positions and rotations; filled samples are smoothed too."""

    name = "smooth"

    def __init__(self, options: SmoothOptions, layout: RigLayout) -> None:
        self.filter = OneEuro(len(layout), options.rate_hz, options.min_cutoff_hz, options.beta, options.d_cutoff_hz)

    def process(self, frame: Frame, ring: Ring) -> Frame:
        frame.positions, frame.rotations = self.filter.step(frame.positions, frame.rotations, frame.valid)
        return frame


def build(options: SmoothOptions, layout: RigLayout) -> SmoothStage:
    return SmoothStage(options, layout)


SPEC = StageSpec(kind="smooth", options=SmoothOptions, build=build)

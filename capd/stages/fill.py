"""The live gap-fill stage: fills a marker rig's lost markers from the ring's measured history; numerics elsewhere.

Donors come from the rig's skeleton (``capd.donors``) or, without one, from every other marker
channel (not from channels a model computed), ranked by the filler's own rigidity statistics
(``capd.processing.donors``); the numerics from
``capd.processing.fill``; a gap's deformation model learns from the measured frames the rig's
ring holds (``Ring.history``, read in place), so the stage keeps no history of its own.
"""

from __future__ import annotations

from dataclasses import dataclass

from capd.donors import donor_candidates, marker_source
from capd.errors import Problem
from capd.frame import ChannelKind, Frame
from capd.processing.donors import every_other
from capd.processing.fill import LiveFiller
from capd.rig_context import RigContext
from capd.ring import Ring
from capd.stages import StageSpec


@dataclass(frozen=True)
class FillOptions:
    """``[[stage]] kind = "fill"``: live gap filling of a marker rig (donors from ``[rig] sdf`` if set)."""

    source: str | None = None  # the SDF's marker source; its first one if unset
    donors: int = 4
    max_extrapolate_s: float = 0.1  # constant-velocity fallback, at most this long
    stats_halflife_s: float = 4.0  # memory of the donor rigidity statistics
    neighbours: int = 4  # markers whose place steers a long gap's deformation model (0: rigid only)
    history_s: float = 3.0  # the measured frames (from the rig's ring) a gap's model learns from
    regressors: int = 8  # markers a short gap's regression predicts its marker from (0: none)

    def check(self) -> list[Problem]:
        problems = []
        if self.donors < 3:
            problems.append(Problem("donors", "a rigid fit needs at least 3"))
        for name in ("neighbours", "history_s", "regressors"):
            if getattr(self, name) < 0:
                problems.append(Problem(name, "must not be negative"))
        return problems


class FillStage:
    """Live gap filling: fills missing markers of each frame, marking them filled."""

    name = "fill"

    def __init__(self, options: FillOptions, context: RigContext) -> None:
        # The rig's gap filler when this stage comes first (an optical tracker predicts from it too).
        self.filler = context.gap_filler or live_filler(options, context)
        self.ring: Ring = context.ring

    def process(self, frame: Frame) -> Frame:
        measured = frame.valid & ~frame.filled
        # The ring holds this frame already; the model learns from the frames before it.
        positions, filled = self.filler.step(frame.positions, measured, self.ring.history(skip=1))
        frame.positions = positions
        frame.filled = frame.filled | filled
        frame.valid = frame.valid | filled
        return frame


def live_filler(options: FillOptions, context: RigContext) -> LiveFiller:
    """The live gap filler a fill stage with ``options`` steps over the rig ``context`` describes."""
    if context.skeleton is None:  # any marker set: the filler ranks every other marker itself
        computed = {i for i, c in enumerate(context.layout.channels) if c.kind is not ChannelKind.MARKER}
        candidates, peers = every_other(len(context.layout), computed)  # a model's outputs are no donors
    else:
        source = marker_source(context.skeleton, options.source)
        candidates, peers = donor_candidates(context.skeleton, source, context.layout.names)
    return LiveFiller(
        candidates,
        context.rate_hz,
        donors=options.donors,
        max_extrapolate_s=options.max_extrapolate_s,
        stats_halflife_s=options.stats_halflife_s,
        link_peers=peers,
        neighbours=options.neighbours,
        history_s=options.history_s,
        regressors=options.regressors,
    )


def history_frames(options: FillOptions, rate_hz: float) -> int:
    """The measured frames a fill stage reads from the ring (and the frame being filled)."""
    return round(options.history_s * rate_hz) + 1


SPEC = StageSpec(
    kind="fill", options=FillOptions, build=FillStage, history_frames=history_frames, gap_filler=live_filler
)

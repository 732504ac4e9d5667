"""What every part of one rig shares: its layout, rate, skeleton, clock and ring; built once, no behaviour.

``capd.rig.build_rig`` makes one ``RigContext`` from a config and hands it to the rig's
assembler, each stage and each output, so the rig's facts are stated once (``[rig] rate_hz``,
``[rig] sdf``) and reach every part (and a take's header) by the same path. The ring is the
rig's one history of measured frames (``capd.ring``): the pipeline pushes each frame into it
right after assembly, and stages read their windows from it. A rig whose first stage fills gaps
also has its one live gap filler here, so the fill stage and an optical tracker get the same one
from the builder instead of one part handing its own to another.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from capd.clock import Clock, FakeClock
from capd.frame import RigLayout
from capd.ring import Ring
from capd.skeleton import Skeleton

if TYPE_CHECKING:  # the filler's numerics load only with a rig that fills gaps
    from capd.processing.fill import LiveFiller


@dataclass(frozen=True)
class RigContext:
    """One rig's shared facts and history."""

    layout: RigLayout
    rate_hz: float  # frames per second the rig makes (``[rig] rate_hz``, or its devices' nominal rate)
    skeleton: Skeleton | None  # ``[rig] sdf`` loaded; None for a rig without one
    sdf: str | None  # ``[rig] sdf`` as the config names it (a take's header records it)
    clock: Clock
    ring: Ring
    # The rig's one live gap filler when its first stage fills gaps: that stage steps it on each
    # measured frame, and an optical tracker predicts its lost markers from it (one prediction
    # per frame, not two). Built by ``capd.rig`` from that stage's options, handed to both.
    gap_filler: LiveFiller | None = None

    @property
    def name(self) -> str:
        return self.layout.name

    def frames_for(self, seconds: float) -> int:
        """How many of the rig's frames ``seconds`` lasts, rounded."""
        return round(seconds * self.rate_hz)


def offline_context(layout: RigLayout, rate_hz: float, skeleton: Skeleton | None = None, *, sdf: str | None = None,
                    ring_frames: int = 1024, clock: Clock | None = None) -> RigContext:  # fmt: skip
    """A context for parts run outside a pipeline (``capd.stages.run_offline``, benchmarks): no
    devices, ``clock`` (one that stands still by default) and a ring of ``ring_frames``."""
    return RigContext(layout=layout, rate_hz=rate_hz, skeleton=skeleton, sdf=sdf, clock=clock or FakeClock(),
                      ring=Ring(ring_frames, len(layout)))  # fmt: skip

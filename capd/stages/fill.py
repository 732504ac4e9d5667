"""The gap-fill stage (live, causal) and the SDF glue that picks each marker's donors; numerics elsewhere.

The SDF says which markers ride which link. A marker's donor candidates are the other markers
of its own link first, then those of the segments within two joints of it (a whole-link gap
still has donors). The numerics live in ``capd.processing.fill``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from capd.errors import Problem, SkeletonError
from capd.frame import Frame, RigLayout
from capd.processing.fill import LiveFiller, MeasuredHistory
from capd.ring import Ring
from capd.skeleton import Skeleton, Source, load_sdf, sdf_problems
from capd.stages import StageSpec

_HOPS = 2


@dataclass(frozen=True)
class FillOptions:
    """``[[stage]] kind = "fill"``: live gap filling of a marker rig."""

    sdf: str = "cmu-41"
    source: str | None = None  # the SDF's marker source; its first one if unset
    rate_hz: float = 120.0  # the rig's frame rate
    donors: int = 4
    max_extrapolate_s: float = 0.1  # constant-velocity fallback, at most this long
    stats_halflife_s: float = 4.0  # memory of the donor rigidity statistics
    neighbours: int = 4  # markers whose place steers a long gap's deformation model (0: rigid only)
    history_s: float = 3.0  # the measured frames a gap's model learns from (the stage keeps them)

    def check(self) -> list[Problem]:
        problems = sdf_problems(self.sdf)
        if self.rate_hz <= 0:
            problems.append(Problem("rate_hz", "must be positive"))
        if self.donors < 3:
            problems.append(Problem("donors", "a rigid fit needs at least 3"))
        if self.neighbours < 0 or self.history_s < 0:
            problems.append(Problem("neighbours" if self.neighbours < 0 else "history_s", "must not be negative"))
        return problems


def marker_source(skeleton: Skeleton, name: str | None) -> Source:
    """The SDF's marker source ``name`` (or its first); SkeletonError when it has none."""
    try:
        source = skeleton.source(name, kind=None if name else "markers")
    except KeyError:
        raise SkeletonError(skeleton.path, [Problem("sources", f"no marker source {name or ''}".strip())]) from None
    if source.kind != "markers":
        raise SkeletonError(skeleton.path, [Problem(f"sources.{source.name}", "is not a marker source")])
    return source


def donor_candidates(
    skeleton: Skeleton, source: Source, labels: Sequence[str]
) -> tuple[list[list[int]], list[list[int]]]:
    """Per column of ``labels``: donor candidates (best first) and same-link peers.

    A label the SDF does not place gets no candidates (only extrapolation can fill it).
    """
    column_of = {source.label_key(label): i for i, label in enumerate(labels)}
    markers_of_segment: dict[str, list[int]] = {}
    link_columns: dict[str, list[int]] = {}
    for link_name, markers in source.links.items():
        columns = [column_of[m] for m in markers if m in column_of]
        link_columns[link_name] = columns
        segment = skeleton.links[link_name].proximal
        markers_of_segment.setdefault(segment, []).extend(columns)
    neighbours: dict[str, set[str]] = {name: set() for name in skeleton.joints}
    for joint in skeleton.joints.values():
        if joint.parent is not None:
            neighbours[joint.name].add(joint.parent)
            neighbours[joint.parent].add(joint.name)
    candidates: list[list[int]] = [[] for _ in labels]
    peers: list[list[int]] = [[] for _ in labels]
    for link_name, columns in link_columns.items():
        start = skeleton.links[link_name].proximal
        ordered = list(columns)
        seen = {start}
        frontier = deque([(start, 0)])
        while frontier:
            segment, hops = frontier.popleft()
            ordered.extend(c for c in markers_of_segment.get(segment, []) if c not in ordered)
            if hops < _HOPS:
                for nxt in sorted(neighbours[segment] - seen):
                    seen.add(nxt)
                    frontier.append((nxt, hops + 1))
        for column in columns:
            candidates[column] = [c for c in ordered if c != column]
            peers[column] = [c for c in columns if c != column]
    return candidates, peers


class FillStage:
    """Live gap filling: fills missing markers of each frame, marking them filled."""

    name = "fill"

    def __init__(self, options: FillOptions, layout: RigLayout, skeleton: Skeleton) -> None:
        source = marker_source(skeleton, options.source)
        candidates, peers = donor_candidates(skeleton, source, layout.names)
        self.filler = LiveFiller(
            candidates,
            options.rate_hz,
            donors=options.donors,
            max_extrapolate_s=options.max_extrapolate_s,
            stats_halflife_s=options.stats_halflife_s,
            link_peers=peers,
            neighbours=options.neighbours,
            history_s=options.history_s,
        )
        self.history = MeasuredHistory(self.filler.history_frames, len(layout))

    def process(self, frame: Frame, ring: Ring) -> Frame:
        measured = frame.valid & ~frame.filled
        positions, filled = self.filler.step(frame.positions, measured, self.history)
        self.history.push(frame.positions, measured)
        frame.positions = positions
        frame.filled = frame.filled | filled
        frame.valid = frame.valid | filled
        return frame


def build(options: FillOptions, layout: RigLayout) -> FillStage:
    return FillStage(options, layout, load_sdf(options.sdf))


SPEC = StageSpec(kind="fill", options=FillOptions, build=build)

"""Which markers can stand in for a lost one, from an SDF: donor candidates and same-link peers; no numerics.

The SDF says which markers ride which link. A marker's donor candidates are the other markers
of its own link first, then those of the segments within two joints of it (a whole-link gap
still has donors). The live fill stage, the optical tracker's prediction and ``capd fill`` all
pick donors from these lists (``capd.processing.fill`` does the arithmetic).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

from capd.errors import Problem, SkeletonError
from capd.skeleton import Skeleton, Source

_HOPS = 2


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

"""Gap-fill donors found from a take itself, for marker sets no SDF names; no SDF, no frames.

A donor of a marker is a marker that moves rigidly with it: the distance between the two varies
little. For each marker, every other marker is ranked by the standard deviation of that distance
over the frames where both are seen (the statistic Vicon's and QTM's rigid-body fills and the
offline fill's own choice use), on an even sample of the take's frames so that an hour of capture
costs no more than a minute of it. Pairs seen together too rarely are not ranked. The fills then
pick, gap by gap, the most rigid of these candidates that are visible around the gap.
"""

from __future__ import annotations

from collections.abc import Collection

import numpy as np

from capd.frame import BoolArray, FloatArray

DEFAULT_CANDIDATES = 10
_SAMPLE_FRAMES = 4000
_MIN_SHARED_FRAMES = 10
_MIN_SHARED_SHARE = 0.2  # of the frames the marker is seen in
_PEERS = 3


def rank_by_rigidity(
    positions: FloatArray,
    valid: BoolArray,
    count: int = DEFAULT_CANDIDATES,
    excluded: Collection[int] = (),
) -> tuple[list[list[int]], list[list[int]]]:
    """Per marker: its donor candidates (most rigid first, at most ``count``) and its closest peers.

    ``positions`` (T, N, 3), ``valid`` (T, N). Columns in ``excluded`` (points that are not
    markers, such as a model's angles) neither get candidates nor serve as donors."""
    frames, markers = valid.shape
    rows = np.unique(np.linspace(0, max(frames - 1, 0), min(frames, _SAMPLE_FRAMES)).round().astype(np.intp))
    sample = positions[rows]
    seen = valid[rows]
    banned = np.zeros(markers, dtype=bool)
    banned[list(excluded)] = True
    candidates: list[list[int]] = [[] for _ in range(markers)]
    peers: list[list[int]] = [[] for _ in range(markers)]
    for marker in range(markers):
        if banned[marker] or not seen[:, marker].any():
            continue
        both = seen & seen[:, marker : marker + 1]
        shared = both.sum(axis=0)
        distance = np.linalg.norm(sample - sample[:, marker : marker + 1], axis=2)
        distance = np.where(both, distance, 0.0)
        mean = distance.sum(axis=0) / np.maximum(shared, 1)
        variance = np.where(both, (distance - mean) ** 2, 0.0).sum(axis=0) / np.maximum(shared, 1)
        spread = np.sqrt(variance)
        needed = max(_MIN_SHARED_FRAMES, _MIN_SHARED_SHARE * seen[:, marker].sum())
        spread[(shared < needed) | banned] = np.inf
        spread[marker] = np.inf
        order = np.argsort(spread, kind="stable")
        ranked = [int(c) for c in order if np.isfinite(spread[c])][:count]
        candidates[marker] = ranked
        peers[marker] = ranked[:_PEERS]
    return candidates, peers


def every_other(markers: int, excluded: Collection[int] = ()) -> tuple[list[list[int]], list[list[int]]]:
    """Every marker a candidate of every other (a live filler ranks them by its own statistics)."""
    banned = set(excluded)
    allowed = [c for c in range(markers) if c not in banned]
    candidates = [[] if m in banned else [c for c in allowed if c != m] for m in range(markers)]
    return candidates, [[] for _ in range(markers)]

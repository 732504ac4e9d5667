"""Joining a TrackIR frame's stripes into blobs (sub-pixel centroids), a compiled kernel; no decoding here.

A frame's stripes (``protocol.StripeTable``: line, first and last pixel, x-sum, intensity sum)
are runs of lit pixels; runs on neighbouring lines that share a column belong to one blob. The
host does this for every exposure of every camera (720 a second in a six-camera studio), so it
is one pass of a union-find over the stripes in line order, each run compared only with the runs
of the line above that can reach it, not a numpy pass over every pair of stripes. It lives
beside the protocol module rather than in it because it is compiled (``capd.jit``), which a
pure protocol module may not import.
"""

from __future__ import annotations

import numpy as np

from capd.drivers.trackir.protocol import StripeTable
from capd.frame import FloatArray
from capd.jit import kernel


def stripes_to_blobs(table: StripeTable) -> FloatArray:
    """Blobs (K, 3) ``u, v, pixel count`` from stripes (N, 5): runs on neighbouring lines that
    share a column belong to one blob; the centroid is weighted by intensity (pixel centres at
    integer coordinates). Blobs come out in the order of their first stripe by line, then
    column (a camera's own order of its stripes)."""
    if not len(table):
        return np.zeros((0, 3))
    table = np.ascontiguousarray(table, dtype=np.int64)
    blobs = np.empty((len(table), 3))
    count = _join(table, blobs)
    if count < 0:  # a camera sends its stripes in order; stripes from elsewhere are sorted first
        count = _join(np.ascontiguousarray(table[np.lexsort((table[:, 1], table[:, 0]))]), blobs)
    return blobs[:count]


def warm_up() -> None:
    """Compile the kernel (or load it from the cache) on a frame of two touching stripes."""
    stripes_to_blobs(np.array([[0, 0, 1, 1, 2], [1, 1, 2, 1, 2]], dtype=np.int64))


@kernel
def _join(table: StripeTable, blobs: FloatArray) -> int:
    """Into the first rows of ``blobs``, the blobs of ``table``'s stripes; how many there are, or
    -1 if the stripes are not ordered by line, then first pixel."""
    count = len(table)
    for stripe in range(1, count):
        if (table[stripe, 0], table[stripe, 1]) < (table[stripe - 1, 0], table[stripe - 1, 1]):
            return -1
    parent = np.arange(count)
    above = 0  # the first stripe of the line above that may still touch a stripe of this line
    for stripe in range(count):
        line, hstart, hstop = table[stripe, 0], table[stripe, 1], table[stripe, 2]
        # Stripes of older lines, and of the line above that end before this one starts, touch
        # neither this stripe nor any later one of its line (they start further right).
        while above < stripe and (
            table[above, 0] < line - 1 or (table[above, 0] == line - 1 and table[above, 2] < hstart)
        ):
            above += 1
        other = above
        while other < stripe and table[other, 0] == line - 1 and table[other, 1] <= hstop:
            if table[other, 2] >= hstart:
                _union(parent, other, stripe)
            other += 1
    blob_of = np.full(count, -1, dtype=np.int64)  # per root, its blob's number
    weights = np.zeros(count)
    found = 0
    for stripe in range(count):
        root = _find(parent, stripe)
        if blob_of[root] < 0:  # numbered by their first stripe
            blob_of[root] = found
            blobs[found, 0] = blobs[found, 1] = blobs[found, 2] = 0.0
            found += 1
        blob = blob_of[root]
        weight = table[stripe, 4]
        weights[blob] += weight
        blobs[blob, 0] += table[stripe, 1] * weight + table[stripe, 3]
        blobs[blob, 1] += table[stripe, 0] * weight
        blobs[blob, 2] += table[stripe, 2] - table[stripe, 1] + 1
    for blob in range(found):
        blobs[blob, 0] /= weights[blob]
        blobs[blob, 1] /= weights[blob]
    return found


@kernel
def _find(parent: np.ndarray, node: int) -> int:
    while parent[node] != node:
        parent[node] = parent[parent[node]]
        node = parent[node]
    return node


@kernel
def _union(parent: np.ndarray, one: int, other: int) -> None:
    one, other = _find(parent, one), _find(parent, other)
    if one != other:
        parent[max(one, other)] = min(one, other)

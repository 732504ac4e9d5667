"""Matching blobs across cameras by epipolar geometry into unlabelled 3-D points; no labelling.

Every pair of blobs from two cameras whose rays pass within ``tolerance_px`` of each other (the
epipolar distance, measured as the rays' closest approach over their depth, times the focal
length) seeds a candidate point. Each candidate gathers the nearest blob of every other camera
whose ray passes as close, and candidates are accepted greedily, most views first and then
smallest residual, each blob seeding at most one point. A blob that already supports an accepted
point may still support another (two markers merged into one blob), but never seed one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from capd.frame import BoolArray, FloatArray
from capd.optical.camera import CameraRig
from capd.optical.triangulate import triangulate

NO_BLOB = -1


@dataclass(frozen=True)
class Matches:
    """Points matched across cameras: positions (P, 3), residuals (P,) metres, and for each point
    and camera the index of the blob used (P, C), ``NO_BLOB`` where the camera did not see it."""

    positions: FloatArray
    residual: FloatArray
    views: np.ndarray

    @classmethod
    def none(cls, camera_count: int) -> Matches:
        return cls(np.zeros((0, 3)), np.zeros(0), np.zeros((0, camera_count), dtype=np.int64))


def closest_approach(
    first_centres: FloatArray, first_dirs: FloatArray, second_centres: FloatArray, second_dirs: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """For pairs of rays (P, 3 centres and unit directions of each): the distance of closest
    approach, the depths along the first and the second ray there (P,), and the midpoints (P, 3)."""
    w0 = first_centres - second_centres
    b = np.einsum("pj,pj->p", first_dirs, second_dirs)
    d = np.einsum("pj,pj->p", first_dirs, w0)
    e = np.einsum("pj,pj->p", second_dirs, w0)
    denom = np.maximum(1.0 - b * b, 1e-12)
    s = (b * e - d) / denom
    t = (e - b * d) / denom
    on_first = first_centres + s[:, None] * first_dirs
    on_second = second_centres + t[:, None] * second_dirs
    between = on_first - on_second
    gap = np.sqrt(np.einsum("pj,pj->p", between, between))
    return gap, s, t, (on_first + on_second) / 2.0


class BlobRays:
    """One frame's blob rays of every camera stacked (K, 3), each with its camera and its index
    among that camera's blobs, for work on all cameras at once."""

    def __init__(self, directions: Sequence[FloatArray]) -> None:
        self.sizes = [len(d) for d in directions]
        self.count = sum(self.sizes)
        self.directions = np.concatenate([np.reshape(d, (-1, 3)) for d in directions])
        self.camera_of = np.repeat(np.arange(len(directions)), self.sizes)
        self.first = np.concatenate([[0], np.cumsum(self.sizes)[:-1]]).astype(np.int64)  # (C,)
        self.local = np.arange(self.count) - self.first[self.camera_of]

    def index(self, views: np.ndarray) -> np.ndarray:
        """The stacked index of each blob of ``views`` (N, C) (meaningless where ``NO_BLOB``)."""
        stacked: np.ndarray = views + self.first
        return stacked

    def rays(self, views: np.ndarray) -> FloatArray:
        """The ray (N, C, 3) of each blob of ``views``, zero where ``NO_BLOB``."""
        with_zero = np.concatenate([self.directions, np.zeros((1, 3))])
        rays: FloatArray = with_zero[np.where(views == NO_BLOB, self.count, self.index(views))]
        return rays

    def centre_along(self, centres: FloatArray) -> FloatArray:
        """Each blob's camera centre (``centres`` (C, 3)) along the blob's ray (K,)."""
        along: FloatArray = np.einsum("kj,kj->k", centres[self.camera_of], self.directions)
        return along

    def padded(self, values: FloatArray, fill: float) -> FloatArray:
        """Values per blob (M, K) laid out per camera (M, C, widest camera), ``fill`` beyond a
        camera's blobs."""
        widest = max(self.sizes)
        padded = np.full((len(values), len(self.sizes) * widest), fill)
        padded[:, self.camera_of * widest + self.local] = values
        return padded.reshape(len(values), len(self.sizes), widest)

    def split(self, keep: BoolArray) -> list[FloatArray]:
        """Each camera's rays (K_c, 3) among the blobs kept."""
        sizes = np.bincount(self.camera_of[keep], minlength=len(self.sizes))
        return np.split(self.directions[keep], np.cumsum(sizes)[:-1])


def match(
    rig: CameraRig,
    directions: Sequence[FloatArray],
    tolerance_px: float = 2.0,
    min_views: int = 2,
    min_separation_m: float = 0.005,
) -> Matches:
    """Unlabelled points from the blob rays of every camera (``directions[c]`` is (K_c, 3))."""
    cameras = len(rig)
    blobs = BlobRays(directions)
    if sum(1 for size in blobs.sizes if size) < 2:
        return Matches.none(cameras)
    camera_of = blobs.camera_of
    dirs = blobs.directions
    centres = rig.centres[camera_of]
    focal = rig.focal[camera_of]
    first, second = np.nonzero(camera_of[:, None] < camera_of[None, :])  # blobs of two cameras, each pair once
    gap, s, t, mid = closest_approach(centres[first], dirs[first], centres[second], dirs[second])
    depth = np.minimum(s, t)
    ok = (depth > 0.05) & (gap * np.minimum(focal[first], focal[second]) < tolerance_px * depth)
    first, second, candidates = first[ok], second[ok], mid[ok]
    if not len(first):
        return Matches.none(cameras)
    count = len(candidates)
    views = np.full((count, cameras), NO_BLOB, dtype=np.int64)
    seed_a = camera_of[first]
    seed_b = camera_of[second]
    rows = np.arange(count)
    views[rows, seed_a] = blobs.local[first]
    views[rows, seed_b] = blobs.local[second]
    # Each candidate's nearest blob in every camera (smallest angle off the candidate's direction).
    offset = candidates[:, None, :] - rig.centres[None, :, :]  # (P, C, 3)
    distance = np.maximum(np.sqrt(np.einsum("pcj,pcj->pc", offset, offset)), 1e-9)
    cosines = (candidates @ dirs.T - blobs.centre_along(rig.centres)) / distance[:, camera_of]
    padded = blobs.padded(cosines, -np.inf)  # (P, C, widest)
    nearest = padded.argmax(axis=2)
    best = np.clip(np.take_along_axis(padded, nearest[..., None], axis=2)[..., 0], -1.0, 1.0)
    angle = np.sqrt(np.maximum(2.0 * (1.0 - best), 0.0))
    support = (views == NO_BLOB) & (angle * rig.focal < tolerance_px)
    views[support] = nearest[support]
    positions, residual = triangulate(rig.centres, blobs.rays(views), views != NO_BLOB)
    view_count = (views != NO_BLOB).sum(axis=1)
    order = np.lexsort((residual, -view_count))
    usable = (view_count >= min_views) & np.isfinite(residual)
    stacked = blobs.index(views)
    seen = (views != NO_BLOB).tolist()
    blob_of = stacked.tolist()
    seeds = list(zip(stacked[rows, seed_a].tolist(), stacked[rows, seed_b].tolist(), strict=True))
    seeded = [False] * blobs.count
    accepted: list[int] = []
    accepted_points: list[list[float]] = []
    points = positions.tolist()
    for index in order[usable[order]].tolist():
        a, b = seeds[index]
        if seeded[a] or seeded[b]:
            continue
        point = points[index]
        if any(math.dist(point, kept) < min_separation_m for kept in accepted_points):
            continue
        accepted.append(index)
        accepted_points.append(point)
        for blob, used in zip(blob_of[index], seen[index], strict=True):
            if used:
                seeded[blob] = True
    return Matches(positions[accepted], residual[accepted], views[accepted])

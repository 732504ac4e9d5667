"""Matching blobs across cameras by epipolar geometry into unlabelled 3-D points; no labelling.

Every pair of blobs from two cameras whose rays pass within ``tolerance_px`` of each other (the
epipolar distance, measured as the rays' closest approach over their depth, times the focal
length) seeds a candidate point. Each candidate gathers the nearest blob of every other camera
whose ray passes as close, and candidates are accepted greedily, most views first and then
smallest residual, each blob seeding at most one point. A blob that already supports an accepted
point may still support another (two markers merged into one blob), but never seed one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from capd.frame import BoolArray, FloatArray
from capd.jit import kernel
from capd.optical.camera import CameraRig, IntArray
from capd.optical.triangulate import triangulate_rays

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


class BlobRays:
    """One frame's blob rays of every camera stacked (K, 3), ordered by camera, with the camera
    of each and where each camera's blobs start, for work on all cameras at once."""

    def __init__(self, directions: FloatArray, camera_of: IntArray, camera_count: int) -> None:
        self.directions = directions
        self.camera_of = camera_of
        self.count = len(directions)
        self.sizes: IntArray = np.bincount(camera_of, minlength=camera_count)
        self.first: IntArray = np.zeros(camera_count, dtype=np.int64)  # (C,)
        np.cumsum(self.sizes[:-1], out=self.first[1:])

    @classmethod
    def per_camera(cls, directions: Sequence[FloatArray]) -> BlobRays:
        """The rays of ``directions[c]`` (K_c, 3), camera c's."""
        sizes = [len(d) for d in directions]
        stacked = np.concatenate([np.reshape(d, (-1, 3)) for d in directions]).astype(np.float64)
        return cls(stacked, np.repeat(np.arange(len(directions), dtype=np.int64), sizes), len(directions))

    def subset(self, keep: BoolArray) -> BlobRays:
        """The blobs kept, renumbered within each camera."""
        return BlobRays(self.directions[keep], self.camera_of[keep], len(self.sizes))

    def split(self) -> list[FloatArray]:
        """Each camera's rays (K_c, 3)."""
        return np.split(self.directions, np.cumsum(self.sizes)[:-1])


def match(
    rig: CameraRig,
    directions: Sequence[FloatArray] | BlobRays,
    tolerance_px: float = 2.0,
    min_views: int = 2,
    min_separation_m: float = 0.005,
) -> Matches:
    """Unlabelled points from the blob rays of every camera (``directions[c]`` is (K_c, 3))."""
    blobs = directions if isinstance(directions, BlobRays) else BlobRays.per_camera(directions)
    if np.count_nonzero(blobs.sizes) < 2:
        return Matches.none(len(rig))
    positions, residual, views = _match(
        (rig.centres, rig.focal),
        (blobs.directions, blobs.camera_of, blobs.first, blobs.sizes),
        float(tolerance_px),
        int(min_views),
        float(min_separation_m),
    )
    return Matches(positions, residual, views)


@kernel
def _match(
    cameras: tuple[FloatArray, FloatArray],
    blobs: tuple[FloatArray, IntArray, IntArray, IntArray],
    tolerance_px: float,
    min_views: int,
    min_separation_m: float,
) -> tuple[FloatArray, FloatArray, IntArray]:
    """``match`` on the cameras' centres and focal lengths and the stacked blobs (rays, camera
    of each, each camera's first and count): positions, residuals and views of the points."""
    centres, focal = cameras
    directions, camera_of, first, sizes = blobs
    count = len(directions)
    camera_count = len(centres)
    # Every pair of blobs of two cameras whose rays pass close seeds a candidate at the middle
    # of their closest approach.
    capacity = count * (count - 1) // 2
    seeds = np.empty((capacity, 2), dtype=np.int64)
    candidates = np.empty((capacity, 3))
    found = 0
    for a in range(count):
        camera_a = camera_of[a]
        ax, ay, az = directions[a, 0], directions[a, 1], directions[a, 2]
        cx, cy, cz = centres[camera_a, 0], centres[camera_a, 1], centres[camera_a, 2]
        for b in range(first[camera_a] + sizes[camera_a], count):  # the blobs of the later cameras
            camera_b = camera_of[b]
            bx, by, bz = directions[b, 0], directions[b, 1], directions[b, 2]
            wx, wy, wz = cx - centres[camera_b, 0], cy - centres[camera_b, 1], cz - centres[camera_b, 2]
            cosine = ax * bx + ay * by + az * bz
            d = ax * wx + ay * wy + az * wz
            e = bx * wx + by * wy + bz * wz
            denominator = max(1.0 - cosine * cosine, 1e-12)
            s = (cosine * e - d) / denominator
            t = (e - cosine * d) / denominator
            gx, gy, gz = wx + s * ax - t * bx, wy + s * ay - t * by, wz + s * az - t * bz
            depth = min(s, t)
            focal_px = min(focal[camera_a], focal[camera_b])
            gap = gx * gx + gy * gy + gz * gz
            if depth > 0.05 and gap * focal_px * focal_px < (tolerance_px * depth) ** 2:  # squared: no root
                seeds[found, 0] = a
                seeds[found, 1] = b
                candidates[found, 0] = cx + s * ax - 0.5 * gx
                candidates[found, 1] = cy + s * ay - 0.5 * gy
                candidates[found, 2] = cz + s * az - 0.5 * gz
                found += 1
    # Each candidate gathers the nearest blob of every other camera (smallest angle off the
    # candidate's direction) that lies within the tolerance.
    views = np.full((found, camera_count), NO_BLOB, dtype=np.int64)
    mask = np.zeros((found, camera_count), dtype=np.bool_)
    rays = np.zeros((found, camera_count, 3))
    view_count = np.zeros(found, dtype=np.int64)
    for p in range(found):
        for end in range(2):
            seed = seeds[p, end]
            views[p, camera_of[seed]] = seed - first[camera_of[seed]]
        for camera in range(camera_count):
            if views[p, camera] == NO_BLOB and sizes[camera] > 0:
                own = directions[first[camera] : first[camera] + sizes[camera]]
                views[p, camera] = _nearest_within(candidates[p], centres[camera], own, tolerance_px / focal[camera])
            if views[p, camera] != NO_BLOB:
                mask[p, camera] = True
                view_count[p] += 1
                for j in range(3):
                    rays[p, camera, j] = directions[first[camera] + views[p, camera], j]
    positions = np.empty((found, 3))
    residual = np.empty(found)
    triangulate_rays((centres, rays), mask, np.inf, np.int64(0), (positions, residual))  # int64: one compilation
    # Accepted greedily, most views first and then smallest residual (ties in candidate order),
    # each blob seeding at most one point.
    by_residual = _stable_order(residual)
    seeded = np.zeros(count, dtype=np.bool_)
    accepted = np.empty(found, dtype=np.int64)
    taken = 0
    for views_wanted in range(camera_count, min_views - 1, -1):
        for index in by_residual:
            if view_count[index] != views_wanted or not np.isfinite(residual[index]):
                continue
            if seeded[seeds[index, 0]] or seeded[seeds[index, 1]]:
                continue
            apart = True
            for k in range(taken):
                square = 0.0
                for j in range(3):
                    square += (positions[index, j] - positions[accepted[k], j]) ** 2
                apart = apart and square >= min_separation_m * min_separation_m
            if not apart:
                continue
            accepted[taken] = index
            taken += 1
            for camera in range(camera_count):
                if mask[index, camera]:
                    seeded[first[camera] + views[index, camera]] = True
    kept_positions = np.empty((taken, 3))
    kept_residual = np.empty(taken)
    kept_views = np.empty((taken, camera_count), dtype=np.int64)
    for k in range(taken):
        kept_residual[k] = residual[accepted[k]]
        for j in range(3):
            kept_positions[k, j] = positions[accepted[k], j]
        for camera in range(camera_count):
            kept_views[k, camera] = views[accepted[k], camera]
    return kept_positions, kept_residual, kept_views


@kernel
def _nearest_within(point: FloatArray, centre: FloatArray, directions: FloatArray, tolerance: float) -> int:
    """Of the rays ``directions`` from ``centre``, the one passing at the smallest angle from
    ``point``, if that angle is under ``tolerance`` (radians); else NO_BLOB."""
    distance = 0.0
    for j in range(3):
        distance += (point[j] - centre[j]) ** 2
    distance = max(np.sqrt(distance), 1e-9)
    best = -np.inf  # the largest projection of the point onto a ray: its cosine times the distance
    nearest = 0
    for blob in range(len(directions)):
        closeness = 0.0
        for j in range(3):
            closeness += (point[j] - centre[j]) * directions[blob, j]
        if closeness > best:
            best = closeness
            nearest = blob
    angle = np.sqrt(max(2.0 * (1.0 - min(max(best / distance, -1.0), 1.0)), 0.0))
    return nearest if angle < tolerance else NO_BLOB


@kernel
def _stable_order(values: FloatArray) -> IntArray:
    """The indices that sort ``values``, equal values in index order (a bottom-up merge sort:
    numba's own sorts cost a second to compile)."""
    count = len(values)
    order = np.arange(count)
    spare = np.empty(count, dtype=np.int64)
    width = 1
    while width < count:
        for low in range(0, count, 2 * width):
            middle = min(low + width, count)
            high = min(low + 2 * width, count)
            i, j = low, middle
            for k in range(low, high):
                if j < high and (i >= middle or values[order[j]] < values[order[i]]):
                    spare[k] = order[j]
                    j += 1
                else:
                    spare[k] = order[i]
                    i += 1
        order, spare = spare, order
        width *= 2
    return order

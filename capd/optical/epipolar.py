"""Matching blobs across cameras by epipolar geometry into unlabelled 3-D points; no labelling.

Every pair of blobs from two cameras whose rays pass within ``tolerance_px`` of each other (the
epipolar distance, measured as the rays' closest approach over their depth, times the focal
length) seeds a candidate point. Each candidate gathers the nearest blob of every other camera
whose ray passes as close, and candidates are accepted greedily, most views first and then
smallest residual, each blob seeding at most one point. A blob that already supports an accepted
point may still support another (two markers merged into one blob), but never seed one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capd.frame import FloatArray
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


def closest_approach(centres: FloatArray, dirs: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """For every pair of rays (K, 3 centres and unit directions): the distance of closest
    approach, the depths along the first and the second ray there (K, K), and the midpoints
    (K, K, 3)."""
    w0 = centres[:, None, :] - centres[None, :, :]
    b = dirs @ dirs.T
    d = np.einsum("ij,ikj->ik", dirs, w0)
    e = np.einsum("kj,ikj->ik", dirs, w0)
    denom = np.maximum(1.0 - b * b, 1e-12)
    s = (b * e - d) / denom
    t = (e - b * d) / denom
    on_first = centres[:, None, :] + s[..., None] * dirs[:, None, :]
    on_second = centres[None, :, :] + t[..., None] * dirs[None, :, :]
    gap = np.linalg.norm(on_first - on_second, axis=2)
    return gap, s, t, (on_first + on_second) / 2.0


def match(
    rig: CameraRig,
    directions: list[FloatArray],
    tolerance_px: float = 2.0,
    min_views: int = 2,
    min_separation_m: float = 0.005,
) -> Matches:
    """Unlabelled points from the blob rays of every camera (``directions[c]`` is (K_c, 3))."""
    cameras = len(rig)
    sizes = [len(d) for d in directions]
    if sum(1 for size in sizes if size) < 2:
        return Matches.none(cameras)
    camera_of = np.repeat(np.arange(cameras), sizes)
    local = np.concatenate([np.arange(size) for size in sizes])
    dirs = np.concatenate([d for d in directions if len(d)])
    centres = rig.centres[camera_of]
    focal = rig.focal[camera_of]
    gap, s, t, mid = closest_approach(centres, dirs)
    depth = np.maximum(np.minimum(s, t), 0.05)
    pair_focal = np.minimum(focal[:, None], focal[None, :])
    ok = (camera_of[:, None] < camera_of[None, :]) & (np.minimum(s, t) > 0.05)
    ok &= gap * pair_focal < tolerance_px * depth
    first, second = np.nonzero(ok)
    if not len(first):
        return Matches.none(cameras)
    candidates = mid[first, second]
    count = len(candidates)
    views = np.full((count, cameras), NO_BLOB, dtype=np.int64)
    seed_a = camera_of[first]
    seed_b = camera_of[second]
    rows = np.arange(count)
    views[rows, seed_a] = local[first]
    views[rows, seed_b] = local[second]
    offset = candidates[:, None, :] - centres[None, :, :]
    unit = offset / np.maximum(np.linalg.norm(offset, axis=2, keepdims=True), 1e-9)
    cosines = np.einsum("pkj,kj->pk", unit, dirs)
    start = 0
    for c, size in enumerate(sizes):
        if size:
            block = cosines[:, start : start + size]
            nearest = np.argmax(block, axis=1)
            best = np.clip(block[rows, nearest], -1.0, 1.0)
            angle = np.sqrt(np.maximum(2.0 * (1.0 - best), 0.0))
            support = (views[:, c] == NO_BLOB) & (angle * rig.focal[c] < tolerance_px)
            views[support, c] = nearest[support]
        start += size
    positions, residual = _triangulate_views(rig, directions, views)
    view_count = (views != NO_BLOB).sum(axis=1)
    order = np.lexsort((residual, -view_count))
    seeded = [np.zeros(size, dtype=bool) for size in sizes]
    accepted: list[int] = []
    usable = (view_count >= min_views) & np.isfinite(residual)
    for index in order[usable[order]].tolist():
        a, b = seed_a[index], seed_b[index]
        if seeded[a][views[index, a]] or seeded[b][views[index, b]]:
            continue
        if accepted and np.min(np.linalg.norm(positions[accepted] - positions[index], axis=1)) < min_separation_m:
            continue
        accepted.append(index)
        for c in np.flatnonzero(views[index] != NO_BLOB).tolist():
            seeded[c][views[index, c]] = True
    chosen = views[accepted]
    final_positions, final_residual = _triangulate_views(rig, directions, chosen)
    return Matches(final_positions, final_residual, chosen)


def _triangulate_views(
    rig: CameraRig, directions: list[FloatArray], views: np.ndarray
) -> tuple[FloatArray, FloatArray]:
    count, cameras = views.shape
    rays = np.zeros((count, cameras, 3))
    mask = views != NO_BLOB
    for c in range(cameras):
        seen = mask[:, c]
        if seen.any():
            rays[seen, c] = directions[c][views[seen, c]]
    return triangulate(rig.centres, rays, mask)

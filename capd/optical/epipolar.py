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


def closest_approach(
    centre_a: FloatArray, dirs_a: FloatArray, centre_b: FloatArray, dirs_b: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """For every ray of A (Ka, 3) against every ray of B (Kb, 3): the distance of closest approach,
    the depths along A and B there (Ka, Kb), and the midpoints (Ka, Kb, 3)."""
    w0 = centre_a - centre_b
    b = dirs_a @ dirs_b.T
    d = dirs_a @ w0
    e = dirs_b @ w0
    denom = np.maximum(1.0 - b * b, 1e-12)
    s = (b * e[None, :] - d[:, None]) / denom
    t = (e[None, :] - b * d[:, None]) / denom
    on_a = centre_a + s[..., None] * dirs_a[:, None, :]
    on_b = centre_b + t[..., None] * dirs_b[None, :, :]
    gap = np.linalg.norm(on_a - on_b, axis=2)
    return gap, s, t, (on_a + on_b) / 2.0


def nearest_rays(points: FloatArray, centre: FloatArray, dirs: FloatArray) -> tuple[np.ndarray, FloatArray]:
    """For points (P, 3): the index of the nearest ray among ``dirs`` (K, 3) from ``centre`` by
    angle, and that angle (radians, small-angle) (P,)."""
    offset = points - centre
    depth = np.linalg.norm(offset, axis=1)
    unit = offset / np.maximum(depth, 1e-9)[:, None]
    cosines = unit @ dirs.T
    nearest = np.argmax(cosines, axis=1)
    best = np.clip(cosines[np.arange(len(points)), nearest], -1.0, 1.0)
    return nearest, np.sqrt(np.maximum(2.0 * (1.0 - best), 0.0))


def match(
    rig: CameraRig,
    directions: list[FloatArray],
    tolerance_px: float = 2.0,
    min_views: int = 2,
    min_separation_m: float = 0.005,
) -> Matches:
    """Unlabelled points from the blob rays of every camera (``directions[c]`` is (K_c, 3))."""
    cameras = len(rig)
    seeds: list[tuple[int, int, np.ndarray, np.ndarray]] = []
    midpoints: list[FloatArray] = []
    for a in range(cameras):
        for b in range(a + 1, cameras):
            if len(directions[a]) == 0 or len(directions[b]) == 0:
                continue
            gap, s, t, mid = closest_approach(rig.centres[a], directions[a], rig.centres[b], directions[b])
            depth = np.minimum(s, t)
            focal = min(rig.focal[a], rig.focal[b])
            ok = (depth > 0.05) & (gap * focal < tolerance_px * np.maximum(depth, 0.05))
            ia, ib = np.nonzero(ok)
            if len(ia):
                seeds.append((a, b, ia, ib))
                midpoints.append(mid[ia, ib])
    if not seeds:
        return Matches.none(cameras)
    candidates = np.concatenate(midpoints)
    count = len(candidates)
    views = np.full((count, cameras), NO_BLOB, dtype=np.int64)
    seed_a = np.concatenate([np.full(len(ia), a) for a, _, ia, _ in seeds])
    seed_b = np.concatenate([np.full(len(ia), b) for _, b, ia, _ in seeds])
    row = 0
    for a, b, ia, ib in seeds:
        views[row : row + len(ia), a] = ia
        views[row : row + len(ia), b] = ib
        row += len(ia)
    for c in range(cameras):
        if len(directions[c]) == 0:
            continue
        nearest, angle = nearest_rays(candidates, rig.centres[c], directions[c])
        support = (views[:, c] == NO_BLOB) & (angle * rig.focal[c] < tolerance_px)
        views[support, c] = nearest[support]
    positions, residual = _triangulate_views(rig, directions, views)
    view_count = (views != NO_BLOB).sum(axis=1)
    order = np.lexsort((residual, -view_count))
    seeded = [np.zeros(len(d), dtype=bool) for d in directions]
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

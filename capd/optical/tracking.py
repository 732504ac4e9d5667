"""Frame-to-frame tracking and labelling of a marker set from camera rays; no I/O, no threads.

``MarkerTracker`` keeps the labelled markers of one rig (an SDF's marker set) from frame to
frame. It starts from a labelled start pose: the first frame whose reconstructed points match
most of the pose (Hungarian assignment within ``acquire_gate_m``) gives the labels. From then on
each frame is solved around a prediction: every labelled marker's predicted position is
projected into each camera, where the markers and the blobs are paired by the assignment with
the smallest total miss (Hungarian), each pair within the gate; each marker is triangulated from
the blobs it took, dropping the worst ray while the rays disagree (a blob of two merged markers
pulls its ray off both), and is not taken at all if they still do. The blobs no marker took are
matched across cameras by epipolar geometry; those points either re-acquire a lost marker near
its prediction (keeping its distances to the markers that move rigidly with it) or pass on as
unlabelled.

A marker seen in the last frames is predicted at constant acceleration (or velocity); a lost one
is predicted by the live gap filler's code, following its donors' rigid motion since it was last
seen (``capd.processing.fill.LiveFiller``, the same prediction that fills it downstream).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from capd.frame import BoolArray, FloatArray
from capd.optical.camera import CameraRig
from capd.optical.epipolar import NO_BLOB, BlobRays, match
from capd.optical.triangulate import ray_distances, triangulate
from capd.processing.fill import LiveFiller
from capd.processing.rigid import apply, kabsch


@dataclass(frozen=True)
class TrackerSettings:
    gate_m: float = 0.02  # how far a marker seen last frame may land from its prediction
    guided_frames: int = 3  # a marker lost for longer is no longer looked for around its prediction
    two_view_gate_m: float = 0.012  # the same for a point from two rays (its depth error is unseen)
    reacquire_gate_m: float = 0.03  # how far a lost marker may be found from its prediction
    acquire_gate_m: float = 0.08  # how far from the start pose a point may be to take its label
    min_acquired: float = 0.6  # share of the start pose that must match before tracking starts
    min_kept: float = 0.2  # below this share of the markers seen ...
    thin_frames: int = 60  # ... for more frames than this, the labels are found again from scratch
    outlier_m: float = 0.0015  # a point whose rays miss it by more (RMS) drops its worst ray
    max_residual_m: float = 0.0025  # a point whose rays still miss it by more is not taken
    match_tolerance_px: float = 2.0  # epipolar tolerance for the blobs no marker took
    rigid_tolerance_m: float = 0.01  # a re-acquired point must keep its distances to steady peers


@dataclass(frozen=True)
class TrackResult:
    """One frame: labelled positions (N, 3), valid (N,), residual (N,) metres, and the points
    seen but not labelled (K, 3)."""

    positions: FloatArray
    valid: BoolArray
    residual: FloatArray
    unlabelled: FloatArray


class MarkerTracker:
    """Labels the markers of one rig frame after frame."""

    def __init__(
        self,
        rig: CameraRig,
        start_pose: FloatArray,
        donors: Sequence[Sequence[int]],
        rate_hz: float,
        *,
        settings: TrackerSettings | None = None,
        link_peers: Sequence[Sequence[int]] | None = None,
    ) -> None:
        self.rig = rig
        self.start_pose = np.asarray(start_pose, dtype=float)
        self.settings = settings or TrackerSettings()
        self.count = len(self.start_pose)
        self.donors = donors
        self.rate_hz = rate_hz
        self.link_peers = link_peers
        self.acquired = False
        self.predictor = self._new_predictor()
        self._prediction = np.zeros((self.count, 3))
        self._has_prediction = np.zeros(self.count, dtype=bool)
        self._history = np.zeros((3, self.count, 3))  # the last three frames, newest first
        self._history_valid = np.zeros((3, self.count), dtype=bool)
        self._thin_frames = 0
        self.acquisitions = 0
        self.reacquired = 0  # lost markers found again among the unmatched points

    def _new_predictor(self) -> LiveFiller:
        return LiveFiller(self.donors, self.rate_hz, max_extrapolate_s=0.05, link_peers=self.link_peers)

    def reset(self) -> None:
        """Forget the labels; the next frames acquire them again from the start pose."""
        self.acquired = False
        self.predictor = self._new_predictor()
        self._has_prediction[:] = False
        self._history_valid[:] = False
        self._thin_frames = 0

    def update(self, directions: Sequence[FloatArray]) -> TrackResult:
        """Label one frame from each camera's blob rays (``directions[c]`` is (K_c, 3))."""
        result = self._track(directions) if self.acquired else self._acquire(directions)
        self._predict(result.positions, result.valid)
        return result

    def _acquire(self, directions: Sequence[FloatArray]) -> TrackResult:
        found = match(self.rig, list(directions), self.settings.match_tolerance_px)
        positions = np.zeros((self.count, 3))
        valid = np.zeros(self.count, dtype=bool)
        residual = np.zeros(self.count)
        everyone = np.ones(self.count, dtype=bool)
        taken = _assign(self.start_pose, everyone, found.positions, self.settings.acquire_gate_m)
        if len(taken) >= 3:
            # The performer stands near, not on, the start pose: move the pose onto the matches as
            # one rigid body, match again tighter, and keep only the markers whose distances to
            # their donors are the start pose's.
            markers = np.array([m for m, _ in taken])
            rotation, translation = kabsch(self.start_pose[markers], found.positions[[p for _, p in taken]])
            moved = apply(rotation, translation, self.start_pose)
            taken = _assign(moved, everyone, found.positions, self.settings.reacquire_gate_m)
            taken = self._keeping_shape(taken, found.positions)
        if len(taken) >= self.settings.min_acquired * self.count:
            self.acquired = True
            self.acquisitions += 1
            for marker, point in taken:
                positions[marker] = found.positions[point]
                residual[marker] = found.residual[point]
                valid[marker] = True
            rest = np.setdiff1d(np.arange(len(found.positions)), [p for _, p in taken])
            return TrackResult(positions, valid, residual, found.positions[rest])
        return TrackResult(positions, valid, residual, found.positions)

    def _keeping_shape(self, taken: list[tuple[int, int]], points: FloatArray) -> list[tuple[int, int]]:
        """The pairs whose point keeps, to the other matched donors of its marker, the distances the
        start pose has (within ``rigid_tolerance_m``, twice for the bending of a joint)."""
        where = dict(taken)
        kept = []
        for marker, point in taken:
            donors = [d for d in list(self.donors[marker])[:4] if d in where]
            if len(donors) < 2:
                kept.append((marker, point))
                continue
            seen = np.linalg.norm(points[[where[d] for d in donors]] - points[point], axis=1)
            rest = np.linalg.norm(self.start_pose[donors] - self.start_pose[marker], axis=1)
            if np.median(np.abs(seen - rest)) < 2 * self.settings.rigid_tolerance_m:
                kept.append((marker, point))
        return kept

    def _track(self, directions: Sequence[FloatArray]) -> TrackResult:
        settings = self.settings
        rig = self.rig
        predicted = self._prediction
        has = self._has_prediction
        blobs = BlobRays(directions)
        # Only the markers seen in the last few frames look for their blobs around their
        # predictions; a longer-lost one's prediction is too loose for that, and it is found again
        # among the points instead (where it must keep its shape).
        recent = self.predictor.frames_missing <= settings.guided_frames
        views = self._guided(np.flatnonzero(has & recent), blobs)
        rays = blobs.rays(views)
        mask = views != NO_BLOB
        positions = np.zeros((self.count, 3))
        residual = np.full(self.count, np.inf)
        solvable = np.flatnonzero(mask.sum(axis=1) >= 2)  # the others stay missing, as triangulate leaves them
        positions[solvable], residual[solvable] = triangulate(rig.centres, rays[solvable], mask[solvable])
        for _ in range(2):
            worse = (residual > settings.outlier_m) & (mask.sum(axis=1) >= 3)
            if not worse.any():
                break
            distances = ray_distances(positions[worse], rig.centres, rays[worse])
            distances[~mask[worse]] = -1.0
            worst = np.argmax(distances, axis=1)
            rows = np.flatnonzero(worse)
            mask[rows, worst] = False
            views[rows, worst] = NO_BLOB
            positions[worse], residual[worse] = triangulate(rig.centres, rays[worse], mask[worse])
        valid = np.isfinite(residual) & (residual < settings.max_residual_m)
        off = np.linalg.norm(np.where(valid[:, None], positions, 0.0) - predicted, axis=1)
        valid &= off < np.where(mask.sum(axis=1) >= 3, settings.gate_m, settings.two_view_gate_m)
        views[~valid] = NO_BLOB
        found = match(rig, self._unexplained(blobs, views, positions[valid]), settings.match_tolerance_px)
        lost = ~valid & has
        taken: list[tuple[int, int]] = []
        if lost.any() and len(found.positions):  # else there is nothing to re-acquire
            sound = np.where((found.residual < settings.max_residual_m)[:, None], found.positions, np.inf)
            taken = _assign(
                predicted,
                lost,
                sound,
                settings.reacquire_gate_m,
                inconsistency=self._consistency(positions, valid, sound),
                tolerance_m=settings.rigid_tolerance_m,
            )
        for marker, point in taken:
            positions[marker] = found.positions[point]
            residual[marker] = found.residual[point]
            valid[marker] = True
        self.reacquired += len(taken)
        rest = np.ones(len(found.positions), dtype=bool)
        rest[[p for _, p in taken]] = False
        positions[~valid] = 0.0
        residual[~valid] = 0.0
        return TrackResult(positions, valid, residual, found.positions[rest])

    def _guided(self, markers: np.ndarray, blobs: BlobRays) -> np.ndarray:
        """Per marker and camera (N, C), the blob the marker takes around its prediction: in each
        camera, the assignment of ``markers`` to blobs with the smallest total miss, each pair
        within the gate."""
        rig = self.rig
        gate = self.settings.gate_m
        views = np.full((self.count, len(rig)), NO_BLOB, dtype=np.int64)
        if len(markers) == 0 or blobs.count == 0:
            return views
        # How far each blob's ray passes from each prediction, at the prediction's depth, for all
        # cameras at once: half its square is the depth times the chord along the ray, and the
        # nearest blobs are found by that (it grows with the miss).
        predicted = self._prediction[markers]
        offset = predicted[:, None, :] - rig.centres[None, :, :]  # (M, C, 3)
        depth = np.sqrt(np.einsum("mcj,mcj->mc", offset, offset))[:, blobs.camera_of]  # (M, K)
        along = predicted @ blobs.directions.T
        along -= blobs.centre_along(rig.centres)
        half_square = depth * (depth - along)
        padded = blobs.padded(half_square, np.inf)  # (M, C, widest)
        nearest = padded.argmin(axis=2)
        near = np.take_along_axis(padded, nearest[..., None], axis=2)[..., 0] < 0.5 * gate * gate
        # Where every marker near a blob has a different nearest blob, taking it is the assignment
        # (no other pairing comes as close); a camera where two want the same one is assigned.
        wanted = (nearest * len(rig) + np.arange(len(rig)))[near]
        ordered = np.sort(wanted)
        contested = np.unique(ordered[1:][ordered[1:] == ordered[:-1]] % len(rig))
        near[:, contested] = False
        rows, columns = np.nonzero(near)
        views[markers[rows], columns] = nearest[rows, columns]
        for camera in contested.tolist():
            start = blobs.first[camera]
            miss = np.sqrt(np.maximum(2.0 * half_square[:, start : start + blobs.sizes[camera]], 0.0))
            near = miss.min(axis=1) < gate
            block = np.where(miss[near] < gate, miss[near], _FAR)
            pairs, chosen = linear_sum_assignment(block)
            close = block[pairs, chosen] < gate
            views[markers[near][pairs[close]], camera] = chosen[close]
        return views

    def _unexplained(self, blobs: BlobRays, views: np.ndarray, seen_points: FloatArray) -> list[FloatArray]:
        """Each camera's blobs no marker took, less those a labelled marker explains (its blob in
        a camera whose view it was not triangulated from): they would come back as copies of it."""
        rig = self.rig
        left = np.ones(blobs.count, dtype=bool)
        left[blobs.index(views)[views != NO_BLOB]] = False
        if left.any() and len(seen_points):
            camera_of = blobs.camera_of[left]
            directions = blobs.directions[left]
            offset = seen_points[None, :, :] - rig.centres[:, None, :]  # (C, P, 3)
            distance = np.sqrt(np.einsum("cpj,cpj->cp", offset, offset))[camera_of]  # (L, P)
            centre_along = np.einsum("lj,lj->l", rig.centres[camera_of], directions)
            cosines = (directions @ seen_points.T - centre_along[:, None]) / distance
            closest = np.clip(cosines.max(axis=1), -1.0, 1.0)
            miss_px = np.sqrt(np.maximum(2.0 * (1.0 - closest), 0.0)) * rig.focal[camera_of]
            left[left] = miss_px >= self.settings.match_tolerance_px
        return blobs.split(left)

    def _consistency(self, positions: FloatArray, valid: BoolArray, points: FloatArray) -> FloatArray:
        """(N, P): how far each point is from keeping each marker's distances to the markers that
        stay at a steady distance from it and are seen now; infinite for a marker with none to check
        against (a lost marker's prediction alone is too loose to trust)."""
        if len(points) == 0:
            return np.zeros((self.count, 0))
        filler = self.predictor
        steady = (filler.spread() < self.settings.rigid_tolerance_m / 3) & valid[None, :]
        np.fill_diagonal(steady, False)
        distance = np.linalg.norm(points[None, :, :] - positions[:, None, :], axis=2)  # (peer, point)
        error = np.abs(distance[None, :, :] - filler.mean_distance[:, :, None])  # (marker, peer, point)
        error = np.where(steady[:, :, None] & np.isfinite(error), error, 0.0)
        worst: FloatArray = error.max(axis=1)
        worst[steady.sum(axis=1) < 1] = np.inf
        return worst

    def _predict(self, positions: FloatArray, valid: BoolArray) -> None:
        filled, predicted = self.predictor.step(positions, valid)
        self._history[1:] = self._history[:-1]
        self._history_valid[1:] = self._history_valid[:-1]
        self._history[0] = positions
        self._history_valid[0] = valid
        x1, x2, x3 = self._history
        v1, v2, v3 = self._history_valid
        ahead = filled.copy()
        # Seen in the last three frames: constant acceleration (limbs swing at up to ~10 m/s);
        # in the last two: constant velocity; lost: where the gap filler puts it.
        steady = v1 & v2 & v3
        ahead[steady] = 3.0 * x1[steady] - 3.0 * x2[steady] + x3[steady]
        moving = v1 & v2 & ~v3
        ahead[moving] = 2.0 * x1[moving] - x2[moving]
        self._prediction = ahead
        self._has_prediction = valid | predicted
        # Too few markers for too long: the performer has gone (or never was where the labels
        # say); start again from the start pose rather than follow stray points.
        self._thin_frames = self._thin_frames + 1 if valid.sum() < self.settings.min_kept * self.count else 0
        if self.acquired and (not self._has_prediction.any() or self._thin_frames > self.settings.thin_frames):
            self.reset()


_FAR = 1e6  # the cost of a pairing outside the gate: the assignment takes it only when it must


def _assign(
    predicted: FloatArray,
    wanted: BoolArray,
    points: FloatArray,
    gate_m: float,
    *,
    inconsistency: FloatArray | None = None,
    tolerance_m: float = 0.01,
) -> list[tuple[int, int]]:
    """(marker, point) pairs: the assignment of points to the wanted markers' predictions with the
    smallest total distance, each pair within ``gate_m`` (and, given ``inconsistency`` (N, P),
    keeping the marker's distances to its steady peers within ``tolerance_m``)."""
    markers = np.flatnonzero(wanted)
    if len(markers) == 0 or len(points) == 0:
        return []
    cost = np.linalg.norm(predicted[markers][:, None] - points[None], axis=2)
    if inconsistency is not None:
        cost = np.where(inconsistency[markers] < tolerance_m, cost, np.inf)
    rows, cols = linear_sum_assignment(np.where(cost < gate_m, cost, _FAR))
    return [(int(markers[r]), int(c)) for r, c in zip(rows, cols, strict=True) if cost[r, c] < gate_m]

"""Frame-to-frame tracking and labelling of a marker set from camera rays; no I/O, no threads.

``MarkerTracker`` keeps the labelled markers of one rig (an SDF's marker set) from frame to
frame. It starts from a labelled start pose: the first whole frame (an exposure of every camera
that is sending) whose reconstructed points match most of the pose (Hungarian assignment within
``acquire_gate_m``) gives the labels. From then on
each frame is solved around a prediction: every labelled marker's predicted position is
projected into each camera, where the markers and the blobs are paired by the assignment with
the smallest total miss (Hungarian), each pair within the gate; each marker is triangulated from
the blobs it took, dropping the worst ray while the rays disagree (a blob of two merged markers
pulls its ray off both), and is not taken at all if they still do. The blobs no marker took are
matched across cameras by epipolar geometry; those points either re-acquire a lost marker near
its prediction (keeping its distances to the markers that move rigidly with it) or pass on as
unlabelled.

A marker seen in the last frames is predicted at constant acceleration (or velocity); a lost one
is predicted by the live gap filler, following its donors' rigid motion since it was last seen
(``capd.processing.fill.LiveFiller``). In a rig whose fill stage comes first the tracker predicts
from the rig's one gap filler (``RigContext.gap_filler``, given by the rig's builder to both:
``share_predictor``): the stage steps it once per frame, and the tracker reads the prediction
that filled the frame before; without one it steps a filler of its own.

The per-frame numerics are compiled kernels (``capd.jit``); ``warm_up`` runs them once when a rig
is built, so that the first frame does not wait for their compilation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from capd.frame import BoolArray, FloatArray
from capd.jit import kernel
from capd.optical.assignment import assign
from capd.optical.camera import CameraRig, IntArray
from capd.optical.epipolar import NO_BLOB, BlobRays, match
from capd.optical.triangulate import triangulate_rays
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
        self._shared = False  # the predictor is a fill stage's, stepped by the stage
        self._unpredicted: tuple[FloatArray, BoolArray] | None = None  # shared: the last frame made
        self._extrapolate_frames = round(_MAX_EXTRAPOLATE_S * rate_hz)
        self._prediction = np.zeros((self.count, 3))
        self._has_prediction = np.zeros(self.count, dtype=bool)
        self._history = np.zeros((3, self.count, 3))  # the last three frames, newest first
        self._history_valid = np.zeros((3, self.count), dtype=bool)
        self._thin_frames = 0
        self._partial_frames = 0  # frames in a row, while acquiring, that were not whole
        self.acquisitions = 0
        self.reacquired = 0  # lost markers found again among the unmatched points

    def _new_predictor(self) -> LiveFiller:
        return LiveFiller(self.donors, self.rate_hz, max_extrapolate_s=_MAX_EXTRAPOLATE_S, link_peers=self.link_peers)

    def share_predictor(self, filler: LiveFiller) -> None:
        """Predict lost markers from ``filler`` instead of a filler of its own: the rig's gap
        filler, over the rig's channels (these markers first), which its first fill stage steps
        on each frame this tracker makes (measured positions only) before the next one is made."""
        self.predictor = filler
        self._shared = True

    def reset(self) -> None:
        """Forget the labels; the next frames acquire them again from the start pose."""
        self.acquired = False
        if not self._shared:  # a shared filler's statistics are the fill stage's
            self.predictor = self._new_predictor()
        self._has_prediction[:] = False
        self._history_valid[:] = False
        self._thin_frames = 0
        self._partial_frames = 0

    def update(self, blobs: BlobRays, *, whole: bool = True) -> TrackResult:
        """Label one frame from the blob rays of every camera. The labels are acquired from a
        ``whole`` frame (every camera that is sending gave its exposure): a marker the acquisition
        misses is not labelled until the labels are found again, and a missing camera's markers
        would be missed. After a few frames in a row none of which is whole (a camera that is
        always late), from any frame: the performer does not stay on the start pose for long."""
        if self._unpredicted is not None:  # the fill stage has stepped its filler on it since
            self._predict(*self._unpredicted)
            self._unpredicted = None
        result = self._track(blobs) if self.acquired else self._acquire(blobs, whole)
        if self._shared:
            self._unpredicted = (result.positions, result.valid)
        else:
            self._predict(result.positions, result.valid)
        return result

    def _acquire(self, blobs: BlobRays, whole: bool) -> TrackResult:
        found = match(self.rig, blobs, self.settings.match_tolerance_px)
        positions = np.zeros((self.count, 3))
        valid = np.zeros(self.count, dtype=bool)
        residual = np.zeros(self.count)
        self._partial_frames = 0 if whole else self._partial_frames + 1
        if 0 < self._partial_frames <= _PARTIAL_FRAMES_WAITED:
            return TrackResult(positions, valid, residual, found.positions)
        taken = _assign(self.start_pose, found.positions, self.settings.acquire_gate_m)
        if len(taken) >= 3:
            # The performer stands near, not on, the start pose: move the pose onto the matches as
            # one rigid body, match again tighter, and keep only the markers whose distances to
            # their donors are the start pose's.
            markers = np.array([m for m, _ in taken])
            rotation, translation = kabsch(self.start_pose[markers], found.positions[[p for _, p in taken]])
            moved = apply(rotation, translation, self.start_pose)
            taken = _assign(moved, found.positions, self.settings.reacquire_gate_m)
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

    def _track(self, blobs: BlobRays) -> TrackResult:
        settings = self.settings
        rig = self.rig
        predicted = self._prediction
        has = self._has_prediction
        # Only the markers seen in the last few frames look for their blobs around their
        # predictions; a longer-lost one's prediction is too loose for that, and it is found again
        # among the points instead (where it must keep its shape).
        count = self.count
        recent = self.predictor.frames_missing[:count] <= settings.guided_frames
        views = self._guided(np.flatnonzero(has & recent), blobs)
        positions = np.empty((self.count, 3))
        residual = np.empty(self.count)
        valid = np.empty(self.count, dtype=bool)
        left = np.empty(blobs.count, dtype=bool)
        limits = (settings.outlier_m, settings.max_residual_m, settings.gate_m, settings.two_view_gate_m)
        _locate(
            (views, predicted),
            (blobs.directions, blobs.camera_of, blobs.first),
            (rig.centres, rig.focal),
            (limits, settings.match_tolerance_px),
            (positions, residual, valid, left),
        )
        found = match(rig, blobs.subset(left), settings.match_tolerance_px)
        lost = ~valid & has
        taken: list[tuple[int, int]] = []
        if lost.any() and len(found.positions):  # else there is nothing to re-acquire
            filler = self.predictor
            steady = filler.spread()[:count, :count] < settings.rigid_tolerance_m / 2
            mean_distance = np.ascontiguousarray(filler.mean_distance[:count, :count])  # the kernel's one layout
            point_of = _reacquire(
                (predicted, lost),
                (positions, valid),
                (found.positions, found.residual),
                (steady, mean_distance),
                (settings.max_residual_m, settings.reacquire_gate_m, settings.rigid_tolerance_m),
            )
            taken = [(marker, point) for marker, point in enumerate(point_of.tolist()) if point >= 0]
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
        views = np.full((self.count, len(self.rig)), NO_BLOB, dtype=np.int64)
        if len(markers) and blobs.count:
            wanted = (self._prediction[markers], markers.astype(np.int64))
            rays = (blobs.directions, blobs.first, blobs.sizes)
            _guide(wanted, self.rig.centres, rays, self.settings.gate_m, views)
        return views

    def _predict(self, positions: FloatArray, valid: BoolArray) -> None:
        filled, predicted = self._filled(positions, valid)
        self._prediction = filled.copy()
        _extrapolate((self._history, self._history_valid), positions, valid, self._prediction)
        self._has_prediction = valid | predicted
        # Too few markers for too long: the performer has gone (or never was where the labels
        # say); start again from the start pose rather than follow stray points.
        self._thin_frames = self._thin_frames + 1 if valid.sum() < self.settings.min_kept * self.count else 0
        if self.acquired and (not self._has_prediction.any() or self._thin_frames > self.settings.thin_frames):
            self.reset()

    def _filled(self, positions: FloatArray, valid: BoolArray) -> tuple[FloatArray, BoolArray]:
        """The frame with the gap filler's predictions of its lost markers, and which it predicts."""
        filler = self.predictor
        if not self._shared:
            return filler.step(positions, valid)
        count = self.count
        last = filler.last_step
        if last is None or not (
            np.array_equal(last[1][:count], valid) and np.array_equal(last[0][:count][valid], positions[valid])
        ):
            # The stage has not stepped this frame: the assembler made the next one before the
            # stages ran (it emitted two at once), or a replay stepped it. Keep the last predictions.
            kept = self._has_prediction & ~valid
            return np.where(kept[:, None], self._prediction, positions), kept
        filled, predicted = last[2][:count], last[3][:count]
        # The stage extrapolates a marker with fewer than three donors in view for up to its own
        # max_extrapolate_s (0.1 s by default, for the fill); a constant-velocity guess that old
        # is too loose to find the marker again near it, so the tracker stops at its own 0.05 s.
        # The rigid predictions (the markers that have donors chosen) it keeps however long.
        lost_long = predicted & (filler.frames_missing[:count] > self._extrapolate_frames)
        if lost_long.any():
            rigid = np.zeros(count, dtype=bool)
            rigid[[m for m in filler.donor_sets if m < count]] = True
            predicted = predicted & ~(lost_long & ~rigid)
        return filled, predicted


_MAX_EXTRAPOLATE_S = 0.05  # a lost marker with too few donors is predicted this long at most
_PARTIAL_FRAMES_WAITED = 3  # frames in a row the acquisition waits for a whole one
_FAR = 1e6  # the cost of a pairing outside the gate: the assignment takes it only when it must


def warm_up(rig: CameraRig) -> None:
    """Run every kernel of the live optical path once on a few made-up blobs, so that they are
    compiled (or loaded from the cache) before the first frame rather than during it."""
    settings = TrackerSettings()
    count = len(rig)
    cameras = np.arange(count)
    rays, _ = rig.blob_rays(cameras, np.zeros((count, 2)))  # one blob per camera, in its corner
    blobs = BlobRays(rays, cameras, count)
    found = match(rig, blobs)
    views = np.full((count, count), NO_BLOB, dtype=np.int64)
    predicted = rig.centres + blobs.directions
    _guide((predicted, cameras), rig.centres, (blobs.directions, blobs.first, blobs.sizes), settings.gate_m, views)
    out = (np.empty((count, 3)), np.empty(count), np.empty(count, dtype=bool), np.empty(blobs.count, dtype=bool))
    limits = (settings.outlier_m, settings.max_residual_m, settings.gate_m, settings.two_view_gate_m)
    _locate((views, predicted), (blobs.directions, blobs.camera_of, blobs.first), (rig.centres, rig.focal),
            (limits, settings.match_tolerance_px), out)  # fmt: skip
    seen = np.ones(count, dtype=bool)
    peers = (np.ones((count, count), dtype=bool), np.ones((count, count)))
    reacquiring = (settings.max_residual_m, settings.reacquire_gate_m, settings.rigid_tolerance_m)
    _reacquire((predicted, seen), (predicted, seen), (found.positions, found.residual), peers, reacquiring)
    _extrapolate((np.zeros((3, count, 3)), np.zeros((3, count), dtype=bool)), predicted, seen, predicted.copy())
    _assign(rig.centres, rig.centres, settings.acquire_gate_m)
    kabsch(np.eye(3), np.eye(3))  # the acquisition's and the rigid bodies' fit


def _assign(predicted: FloatArray, points: FloatArray, gate_m: float) -> list[tuple[int, int]]:
    """(marker, point) pairs: the assignment of points to the markers' predictions with the
    smallest total distance, each pair within ``gate_m``."""
    if len(points) == 0:
        return []
    cost = np.linalg.norm(predicted[:, None] - points[None], axis=2)
    column_of = np.empty(len(predicted), dtype=np.int64)
    assign(np.where(cost < gate_m, cost, _FAR), column_of)
    return [(r, c) for r, c in enumerate(column_of.tolist()) if c >= 0 and cost[r, c] < gate_m]


@kernel
def _guide(
    wanted: tuple[FloatArray, IntArray],
    centres: FloatArray,
    blobs: tuple[FloatArray, IntArray, IntArray],
    gate_m: float,
    views: IntArray,
) -> None:
    """``MarkerTracker._guided`` into ``views``, for the ``wanted`` markers' predictions (M, 3)
    and numbers (M,); ``blobs`` are the rays of every camera (K, 3), where each camera's start
    and how many it has."""
    predicted, markers = wanted
    directions, first, sizes = blobs
    count = len(markers)
    limit = 0.5 * gate_m * gate_m
    for camera in range(len(sizes)):
        size = sizes[camera]
        start = first[camera]
        # How far each blob's ray passes from each prediction, at the prediction's depth: half
        # its square is the depth times the chord along the ray (it grows with the miss).
        half_square = np.empty((count, size))
        for i in range(count):
            ox = predicted[i, 0] - centres[camera, 0]
            oy = predicted[i, 1] - centres[camera, 1]
            oz = predicted[i, 2] - centres[camera, 2]
            depth = np.sqrt(ox * ox + oy * oy + oz * oz)
            for blob in range(start, start + size):
                along = ox * directions[blob, 0] + oy * directions[blob, 1] + oz * directions[blob, 2]
                half_square[i, blob - start] = depth * (depth - along)
        _assign_within(half_square, limit, markers, views[:, camera])


@kernel
def _assign_within(half_square: FloatArray, limit: float, markers: IntArray, view: IntArray) -> None:
    """Into ``view`` (per marker, its blob in one camera): the assignment of markers to blobs
    with the smallest total miss among the pairs whose ``half_square`` (M, K) is under ``limit``.

    The pairs within the gate split markers and blobs into groups that share none; in a group
    where each marker's nearest blob is a different one, taking it is the assignment (no other
    pairing comes as close), and only the groups where two want the same blob are assigned.
    """
    count, size = half_square.shape
    group = np.arange(count + size)  # union-find over markers, then blobs
    nearest = np.full(count, -1, dtype=np.int64)
    for i in range(count):
        best = limit
        for blob in range(size):
            if half_square[i, blob] < limit:
                _join(group, i, count + blob)
                if half_square[i, blob] < best:
                    best = half_square[i, blob]
                    nearest[i] = blob
    taker = np.full(size, -1, dtype=np.int64)
    contested = np.zeros(count + size, dtype=np.bool_)
    for i in range(count):
        if nearest[i] >= 0:
            if taker[nearest[i]] >= 0:
                contested[_root(group, i)] = True
            taker[nearest[i]] = i
    for i in range(count):
        if nearest[i] >= 0 and not contested[_root(group, i)]:
            view[markers[i]] = nearest[i]
    rows = np.empty(count, dtype=np.int64)
    columns = np.empty(size, dtype=np.int64)
    for root in range(count + size):
        if not contested[root]:
            continue
        row_count = column_count = 0
        for i in range(count):
            if nearest[i] >= 0 and _root(group, i) == root:
                rows[row_count] = i
                row_count += 1
        for blob in range(size):
            if _root(group, count + blob) == root:
                columns[column_count] = blob
                column_count += 1
        block = np.empty((row_count, column_count))
        for r in range(row_count):
            for c in range(column_count):
                square = half_square[rows[r], columns[c]]
                block[r, c] = np.sqrt(max(2.0 * square, 0.0)) if square < limit else _FAR
        chosen = np.empty(row_count, dtype=np.int64)
        assign(block, chosen)
        for r in range(row_count):
            if chosen[r] >= 0 and block[r, chosen[r]] < _FAR:
                view[markers[rows[r]]] = columns[chosen[r]]


@kernel
def _root(group: IntArray, node: int) -> int:
    while group[node] != node:
        group[node] = group[group[node]]
        node = group[node]
    return node


@kernel
def _join(group: IntArray, one: int, other: int) -> None:
    group[_root(group, one)] = _root(group, other)


@kernel
def _locate(
    guided: tuple[IntArray, FloatArray],
    blobs: tuple[FloatArray, IntArray, IntArray],
    cameras: tuple[FloatArray, FloatArray],
    limits: tuple[tuple[float, float, float, float], float],
    out: tuple[FloatArray, FloatArray, BoolArray, BoolArray],
) -> None:
    """Each marker triangulated from the blobs it took (``guided``: its blob per camera (N, C)
    and its prediction (N, 3)), dropping the worst of three rays or more while they miss it by
    more than the outlier limit (at most twice), and taken if they then miss it by less than
    the residual limit and it lies within the gate of its prediction (the narrower gate for two
    rays, whose depth error is unseen). Writes ``out``: positions, residuals, which markers are
    taken, and which blobs are left for matching: those no taken marker used, less those a
    taken marker explains (its blob in a camera whose view it was not triangulated from), which
    would come back as copies of it. ``views`` keeps the blobs of the taken markers only.
    """
    views, predicted = guided
    directions, camera_of, first = blobs
    centres = cameras[0]
    (outlier_m, max_residual_m, gate_m, two_view_gate_m), tolerance_px = limits
    positions, residual, valid, left = out
    count, camera_count = views.shape
    rays = np.zeros((count, camera_count, 3))
    mask = np.zeros((count, camera_count), dtype=np.bool_)
    for m in range(count):
        for camera in range(camera_count):
            if views[m, camera] != NO_BLOB:
                mask[m, camera] = True
                for j in range(3):
                    rays[m, camera, j] = directions[first[camera] + views[m, camera], j]
    triangulate_rays((centres, rays), mask, outlier_m, np.int64(2), (positions, residual))  # int64: one compilation
    left[:] = True
    taken = 0
    for m in range(count):
        rays_kept = 0
        for camera in range(camera_count):
            rays_kept += mask[m, camera]
        off = 0.0
        for j in range(3):
            off += (positions[m, j] - predicted[m, j]) ** 2
        gate = gate_m if rays_kept >= 3 else two_view_gate_m
        valid[m] = residual[m] < max_residual_m and np.sqrt(off) < gate
        taken += valid[m]
        for camera in range(camera_count):
            if not (valid[m] and mask[m, camera]):
                views[m, camera] = NO_BLOB
            elif views[m, camera] != NO_BLOB:
                left[first[camera] + views[m, camera]] = False
    seen = np.empty((taken, 3))
    row = 0
    for m in range(count):
        if valid[m]:
            for j in range(3):
                seen[row, j] = positions[m, j]
            row += 1
    _leave_explained(seen, cameras, (directions, camera_of), left, tolerance_px)


@kernel
def _reacquire(
    lost: tuple[FloatArray, BoolArray],
    frame: tuple[FloatArray, BoolArray],
    points: tuple[FloatArray, FloatArray],
    peers: tuple[BoolArray, FloatArray],
    limits: tuple[float, float, float],
) -> IntArray:
    """The point (or -1) each lost marker (``lost``: predictions (N, 3), which are lost) takes
    among ``points`` (positions (P, 3), residuals): the assignment with the smallest total
    distance from the predictions, each pair within the gate, of sound points only (residual
    under the limit) that keep the marker's mean distances (``peers``: which pairs are steady,
    mean distances (N, N)) to its steady peers seen in ``frame`` (positions, valid) within the
    tolerance. ``limits``: residual limit, gate, tolerance (metres). A marker with no steady
    peer seen takes nothing: its prediction alone is too loose to trust."""
    predicted, wanted = lost
    positions, valid = frame
    found, found_residual = points
    steady, mean_distance = peers
    max_residual_m, gate_m, tolerance_m = limits
    markers = np.flatnonzero(wanted)
    cost = np.full((len(markers), len(found)), _FAR)
    for row in range(len(markers)):
        m = markers[row]
        for p in range(len(found)):
            distance = 0.0
            for j in range(3):
                distance += (predicted[m, j] - found[p, j]) ** 2
            distance = np.sqrt(distance)
            if not (found_residual[p] < max_residual_m and distance < gate_m):
                continue
            largest = -1.0  # the largest miss of a steady peer's mean distance
            for peer in range(len(valid)):
                if peer == m or not (valid[peer] and steady[m, peer]):
                    continue
                square = 0.0
                for j in range(3):
                    square += (found[p, j] - positions[peer, j]) ** 2
                largest = max(largest, abs(np.sqrt(square) - mean_distance[m, peer]))
            if 0.0 <= largest < tolerance_m:
                cost[row, p] = distance
    chosen = np.empty(len(markers), dtype=np.int64)
    assign(cost, chosen)
    point_of = np.full(len(wanted), -1, dtype=np.int64)
    for row in range(len(markers)):
        if chosen[row] >= 0 and cost[row, chosen[row]] < _FAR:
            point_of[markers[row]] = chosen[row]
    return point_of


@kernel
def _extrapolate(
    history: tuple[FloatArray, BoolArray], positions: FloatArray, valid: BoolArray, ahead: FloatArray
) -> None:
    """Push the frame (``positions``, ``valid``) into ``history`` (its last three frames, newest
    first) and predict into ``ahead`` the next position of each marker seen in the last three
    frames at constant acceleration (limbs swing at up to ~10 m/s), of each seen in the last
    two at constant velocity; the others keep what ``ahead`` holds (the gap filler's)."""
    past, past_valid = history
    for m in range(len(valid)):
        for age in range(2, 0, -1):
            past_valid[age, m] = past_valid[age - 1, m]
            for j in range(3):
                past[age, m, j] = past[age - 1, m, j]
        past_valid[0, m] = valid[m]
        for j in range(3):
            past[0, m, j] = positions[m, j]
        if past_valid[0, m] and past_valid[1, m]:
            for j in range(3):
                if past_valid[2, m]:
                    ahead[m, j] = 3.0 * past[0, m, j] - 3.0 * past[1, m, j] + past[2, m, j]
                else:
                    ahead[m, j] = 2.0 * past[0, m, j] - past[1, m, j]


@kernel
def _leave_explained(
    points: FloatArray,
    cameras: tuple[FloatArray, FloatArray],
    blobs: tuple[FloatArray, IntArray],
    left: BoolArray,
    tolerance_px: float,
) -> None:
    """Clear ``left`` for the blobs (rays and cameras) whose ray passes within ``tolerance_px`` of
    one of ``points``, in cameras of the given centres and focal lengths (pixels)."""
    centres, focal = cameras
    directions, camera_of = blobs
    for blob in range(len(directions)):
        if not left[blob]:
            continue
        camera = camera_of[blob]
        closest = -1.0
        for p in range(len(points)):
            ox = points[p, 0] - centres[camera, 0]
            oy = points[p, 1] - centres[camera, 1]
            oz = points[p, 2] - centres[camera, 2]
            along = ox * directions[blob, 0] + oy * directions[blob, 1] + oz * directions[blob, 2]
            closest = max(closest, min(along / np.sqrt(ox * ox + oy * oy + oz * oz), 1.0))
        left[blob] = np.sqrt(max(2.0 * (1.0 - closest), 0.0)) * focal[camera] >= tolerance_px

"""Compiled loops of the gap fill (rigidity statistics, per-marker predictions, deformation fits); no policy.

``capd.processing.fill`` decides what to fill and with which donors; these kernels do its
per-frame and per-gap arithmetic on tens of markers, where numpy's per-call overhead would
cost more than the arithmetic itself.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from capd.frame import BoolArray, FloatArray
from capd.jit import kernel
from capd.processing.gaps import IndexArray
from capd.processing.rigid import fit_into, fit_points
from capd.ring import History

IntArray = npt.NDArray[np.int64]
DonorSet = tuple[IndexArray, FloatArray, FloatArray]  # columns, reference places (D, 3), weights
Model = tuple[IndexArray, FloatArray, FloatArray]  # neighbours, linear (3·M, 3), constant (3,)


class Statistics(NamedTuple):
    """A live filler's rigidity statistics, updated in place by ``learn``: per marker pair the
    running mean distance and mean square distance, whether the pair was seen and in how many
    frames, and per marker every position (N, 3) and validity of the frame it was last seen in."""

    mean_distance: FloatArray
    mean_square_distance: FloatArray
    pair_seen: BoolArray
    pair_frames: IntArray
    reference: FloatArray
    reference_valid: BoolArray


class Motion(NamedTuple):
    """Per marker, updated in place by ``learn``: last seen position, smoothed velocity, whether
    it has one, and frames missing (0 for the markers seen now)."""

    last_position: FloatArray
    velocity: FloatArray
    has_velocity: BoolArray
    frames_missing: IntArray


class Rates(NamedTuple):
    """How fast a live filler's statistics forget (``alpha`` per frame) and the frame period (s)."""

    alpha: float
    dt: float


_RIDGE = 1e-4  # of a deformation fit, per frame, on standardised features
_FOLDS = 4  # a live regression's cross-validation folds, contiguous in time
_MIN_FLATNESS = 0.2  # donors whose second spread axis is under this share of the first are collinear


@kernel
def learn(
    positions: FloatArray,
    valid: BoolArray,
    rates: Rates,
    state: Statistics,
    motion: Motion,
) -> None:
    """Fold one frame into a live filler's ``state`` and ``motion``, in place: the distances'
    means are exponential at ``rates.alpha``, and plain means over a pair's first 1/alpha frames
    (an exponential mean started on a pair's first value would weigh that one frame most for
    seconds: the spread would be the distance's departures from its first, noisy value, not
    its variance, and a noisy take's rigid pairs would rank as loosely as any); velocities are
    steps over ``rates.dt``, smoothed."""
    alpha, dt = rates.alpha, rates.dt
    mean_distance, mean_square_distance, pair_seen = state.mean_distance, state.mean_square_distance, state.pair_seen
    pair_frames = state.pair_frames
    reference, reference_valid = state.reference, state.reference_valid
    last_position, velocity = motion.last_position, motion.velocity
    has_velocity, frames_missing = motion.has_velocity, motion.frames_missing
    count = valid.size
    for i in range(count):
        if not valid[i]:
            continue
        for j in range(i, count):
            if not valid[j]:
                continue
            dx = positions[i, 0] - positions[j, 0]
            dy = positions[i, 1] - positions[j, 1]
            dz = positions[i, 2] - positions[j, 2]
            square = dx * dx + dy * dy + dz * dz
            frames = pair_frames[i, j] + 1
            pair_frames[i, j] = pair_frames[j, i] = frames
            rate = max(alpha, 1.0 / frames)
            mean = mean_distance[i, j] + rate * (np.sqrt(square) - mean_distance[i, j])
            mean_square = mean_square_distance[i, j] + rate * (square - mean_square_distance[i, j])
            mean_distance[i, j] = mean_distance[j, i] = mean
            mean_square_distance[i, j] = mean_square_distance[j, i] = mean_square
            pair_seen[i, j] = pair_seen[j, i] = True
    for i in range(count):
        if not valid[i]:
            frames_missing[i] += 1
            continue
        if frames_missing[i] == 0:
            for k in range(3):
                step = (positions[i, k] - last_position[i, k]) / dt
                velocity[i, k] = 0.5 * velocity[i, k] + 0.5 * step if has_velocity[i] else step
            has_velocity[i] = True
        else:
            has_velocity[i] = False
        frames_missing[i] = 0
        for j in range(count):  # loops, not slice assignments: they compile several times faster
            reference_valid[i, j] = valid[j]
            for k in range(3):
                reference[i, j, k] = positions[j, k]
        for k in range(3):
            last_position[i, k] = positions[i, k]


@kernel
def _in_frame(frame: tuple[FloatArray, FloatArray], points: FloatArray, index: int, axis: int) -> float:
    """Coordinate ``axis`` of ``points[index]`` (of (N, 3)) in the frame (R, t): (Rᵀ·(p − t))[axis].

    It takes the point by index: a view per point would cost more than the arithmetic.
    """
    rotation, translation = frame
    coordinate: float = (
        rotation[0, axis] * (points[index, 0] - translation[0])
        + rotation[1, axis] * (points[index, 1] - translation[1])
        + rotation[2, axis] * (points[index, 2] - translation[2])
    )
    return coordinate


@kernel
def _place_into(positions: FloatArray, frame: tuple[FloatArray, FloatArray], model: Model, place: FloatArray) -> None:
    """Write into ``place`` (3,) a deformation model's place of its marker in the donor ``frame``
    (R, t) of ``positions`` (N, 3): with ``model`` (neighbours, linear, constant), ``constant``
    plus ``linear`` (3·M, 3) times the neighbours' places in that frame, flattened."""
    neighbours, linear, constant = model
    for j in range(3):
        place[j] = constant[j]
    for k in range(neighbours.size):
        for i in range(3):
            feature = _in_frame(frame, positions, neighbours[k], i)
            for j in range(3):
                place[j] += feature * linear[3 * k + i, j]


@kernel
def local_places(positions: FloatArray, frames: tuple[FloatArray, FloatArray], model: Model) -> FloatArray:
    """A deformation model's place (T, 3) of its marker in each frame of ``positions`` (T, N, 3),
    given the donor frames there (R (T, 3, 3), t (T, 3))."""
    rotations, translations = frames
    places = np.empty((positions.shape[0], 3))
    for t in range(positions.shape[0]):
        _place_into(positions[t], (rotations[t], translations[t]), model, places[t])
    return places


@kernel
def predict(
    positions: FloatArray, valid: BoolArray, donor_set: DonorSet, anchor: FloatArray, model: Model
) -> tuple[bool, FloatArray]:
    """A live gap's marker in world coordinates, or False when a donor is not seen in this frame.

    The rigid motion of the donors (``donor_set``: columns, where they were when the marker,
    then at ``anchor``, was last seen, and weights) to this frame carries ``anchor`` along.
    With a deformation model (``model``: neighbours, linear, constant; no neighbours for none)
    whose neighbours are all seen, the result is the average of both predictions: their errors
    are loosely correlated, so the average beats either alone (median and tail, bench/gapfill.py).
    """
    donors, source, weights = donor_set
    for k in range(donors.size):
        if not valid[donors[k]]:
            return False, np.zeros(3)
    frame = fit_points(source, positions, donors, weights)
    rotation, translation = frame
    place = anchor.copy()
    neighbours = model[0]
    modelled = neighbours.size > 0
    for k in range(neighbours.size):
        modelled = modelled and valid[neighbours[k]]
    if modelled:
        _place_into(positions, frame, model, place)
        for i in range(3):
            place[i] = 0.5 * (place[i] + anchor[i])  # R and t are affine: averaging places averages predictions
    result = translation.copy()
    for i in range(3):
        result[i] += rotation[i, 0] * place[0] + rotation[i, 1] * place[1] + rotation[i, 2] * place[2]
    return True, result


@kernel
def fit_deformation(
    frames: tuple[FloatArray, IndexArray], marker: int, donor_set: DonorSet, neighbours: IndexArray, recency: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The deformation model (linear (3·M, 3), constant (3,)) of ``marker`` learnt on ``frames``:
    positions (T, N, 3) and the rows (R,) of them to learn from, weighed by ``recency`` (R,).

    ``donor_set``: donor columns, their reference places (D, 3) that define the donor frame and
    their weights. In each frame the marker's place in the donor frame is regressed on its
    ``neighbours``' places there (standardised, ridge ``_RIDGE`` per frame), and the
    standardisation is folded into the returned coefficients.
    """
    history, rows = frames
    donors, reference, weights = donor_set
    count = rows.size
    width = 3 * neighbours.size
    design = np.empty((count, width + 1))
    target = np.empty((count, 3))
    frame = (np.empty((3, 3)), np.empty(3))
    for t in range(count):
        points = history[rows[t]]
        fit_into(reference, points, donors, weights, frame)
        for i in range(3):
            target[t, i] = _in_frame(frame, points, marker, i)
            for k in range(neighbours.size):
                design[t, 3 * k + i] = _in_frame(frame, points, neighbours[k], i)
    mean = np.zeros(width)
    scale = np.zeros(width)
    for t in range(count):  # row by row: the design is laid out by frame
        for f in range(width):
            mean[f] += design[t, f] / count
    for t in range(count):
        for f in range(width):
            scale[f] += (design[t, f] - mean[f]) ** 2 / count
    scale = np.sqrt(scale) + 1e-6
    for t in range(count):
        for f in range(width):
            design[t, f] = (design[t, f] - mean[f]) / scale[f]
        design[t, width] = 1.0
    gram = np.zeros((width + 1, width + 1))
    coefficients = np.zeros((width + 1, 3))  # the moments Σ recency·design·target, then solved in place
    for t in range(count):
        for f in range(width + 1):
            weighted = recency[t] * design[t, f]
            for g in range(f + 1):
                gram[f, g] += weighted * design[t, g]
            for j in range(3):
                coefficients[f, j] += weighted * target[t, j]
    for f in range(width + 1):
        gram[f, f] += _RIDGE * count
    _solve_positive_definite(gram, coefficients)
    linear = np.empty((width, 3))
    constant = coefficients[width].copy()
    for f in range(width):
        for j in range(3):
            linear[f, j] = coefficients[f, j] / scale[f]
            constant[j] -= mean[f] * linear[f, j]
    return linear, constant


@kernel
def _solve_positive_definite(matrix: FloatArray, right: FloatArray) -> None:
    """Solve A·X = B in place for a symmetric positive definite A (its lower triangle, ``matrix``,
    is overwritten by its Cholesky factor) and B (``right``, overwritten by X)."""
    size = matrix.shape[0]
    for j in range(size):
        for k in range(j):
            matrix[j, j] -= matrix[j, k] * matrix[j, k]
        matrix[j, j] = np.sqrt(matrix[j, j])
        for i in range(j + 1, size):
            for k in range(j):
                matrix[i, j] -= matrix[i, k] * matrix[j, k]
            matrix[i, j] /= matrix[j, j]
    for c in range(right.shape[1]):
        for i in range(size):
            for k in range(i):
                right[i, c] -= matrix[i, k] * right[k, c]
            right[i, c] /= matrix[i, i]
        for i in range(size - 1, -1, -1):
            for k in range(i + 1, size):
                right[i, c] -= matrix[k, i] * right[k, c]
            right[i, c] /= matrix[i, i]


@kernel
def fit_live_model(
    history: History,
    marker: int,
    donor_set: DonorSet,
    neighbourhood: tuple[IndexArray, FloatArray],
    settings: tuple[float, int],
) -> tuple[bool, FloatArray, FloatArray]:
    """A live gap's deformation model (linear, constant), shifted to meet the last frame its
    marker was seen in, or False when too few recent frames show it, its donors and neighbours.

    ``history``: a ring of measured frames read in place (``capd.ring.History``: positions
    (H, N, 3), valid (H, N), frames written, how many of the newest to read); ``neighbourhood``:
    the neighbours and every marker (N, 3) in the frame the marker was last seen in;
    ``settings``: the recency weights' time constant in frames and the number of frames to fit
    on at most (the newest, then every k-th before it).
    """
    positions, seen, written = history.positions, history.valid, history.written
    neighbours, last = neighbourhood
    recency_frames, most = settings
    capacity = positions.shape[0]
    kept = history.kept
    donors = donor_set[0]
    rows = np.empty(kept, dtype=np.intp)  # by age in frames, oldest first
    count = 0
    for age in range(kept - 1, -1, -1):
        slot = (written - 1 - age) % capacity
        usable = seen[slot, marker]
        for k in range(donors.size):
            usable = usable and seen[slot, donors[k]]
        for k in range(neighbours.size):
            usable = usable and seen[slot, neighbours[k]]
        if usable:
            rows[count] = age
            count += 1
    if count < 4 * (3 * neighbours.size + 1):
        return False, np.zeros((0, 3)), np.zeros(3)
    step = max(1, count // most)
    taken = (count - 1) // step + 1
    slots = np.empty(taken, dtype=np.intp)
    recency = np.empty(taken)
    for j in range(taken):
        age = rows[count - 1 - (taken - 1 - j) * step]
        slots[j] = (written - 1 - age) % capacity
        recency[j] = np.exp(-age / recency_frames)
    linear, constant = fit_deformation((positions, slots), marker, donor_set, neighbours, recency)
    frame = fit_points(donor_set[1], last, donors, donor_set[2])
    modelled = np.empty(3)
    _place_into(last, frame, (neighbours, linear, constant), modelled)
    for i in range(3):
        constant[i] += _in_frame(frame, last, marker, i) - modelled[i]
    return True, linear, constant


@kernel
def horizon_errors(history: History, marker: int, donor_set: DonorSet, horizons: IndexArray, starts: int) -> FloatArray:
    """How well a live gap's two predictions did on the measured history, per horizon: the mean
    square error (2, H) of the donors' rigid motion (row 0) and of constant velocity (row 1)
    carrying the marker on each of ``horizons`` (H,) frames, increasing, from up to ``starts``
    frames of ``history`` (a ring read in place, as in ``fit_live_model``) where it, its donors
    and the frame before were seen; inf where no start reaches that far.

    The velocity is smoothed as ``learn`` smooths it; the donors' places in each start frame are
    the rigid fit's source, as the live prediction takes them when the marker was last seen.
    """
    positions, seen, written, kept = history.positions, history.valid, history.written, history.kept
    donors, weights = donor_set[0], donor_set[2]
    capacity = positions.shape[0]
    horizon = horizons.size
    squares = np.zeros((2, horizon))
    counts = np.zeros(horizon)
    velocity = np.zeros(3)
    moving = False
    source = np.empty((donors.size, 3))
    frame = (np.empty((3, 3)), np.empty(3))
    stride = max(1, (kept - horizons[horizon - 1]) // max(starts, 1))
    for age in range(kept - 1, 0, -1):  # oldest first, the velocity following the marker's steps
        slot = (written - 1 - age) % capacity
        if not seen[slot, marker]:
            moving = False
            continue
        previous = (slot - 1) % capacity
        if age < kept - 1 and seen[previous, marker]:
            for i in range(3):
                step = positions[slot, marker, i] - positions[previous, marker, i]
                velocity[i] = 0.5 * velocity[i] + 0.5 * step if moving else step
            moving = True
        else:
            moving = False
        if not moving or age % stride != 0:
            continue
        usable = True
        for k in range(donors.size):
            usable = usable and seen[slot, donors[k]]
        if not usable:
            continue
        for k in range(donors.size):
            for i in range(3):
                source[k, i] = positions[slot, donors[k], i]
        for n in range(horizon):
            h = horizons[n]
            if h > age:
                break
            target = (slot + h) % capacity
            usable = seen[target, marker]
            for k in range(donors.size):
                usable = usable and seen[target, donors[k]]
            if not usable:
                continue
            fit_into(source, positions[target], donors, weights, frame)
            rotation, translation = frame
            rigid = 0.0
            constant = 0.0
            for i in range(3):
                carried = translation[i]
                for j in range(3):
                    carried += rotation[i, j] * positions[slot, marker, j]
                rigid += (carried - positions[target, marker, i]) ** 2
                constant += (positions[slot, marker, i] + velocity[i] * h - positions[target, marker, i]) ** 2
            squares[0, n] += rigid
            squares[1, n] += constant
            counts[n] += 1.0
    for h in range(horizon):
        for row in range(2):
            squares[row, h] = squares[row, h] / counts[h] if counts[h] > 0 else np.inf
    return squares


Regression = tuple[IndexArray, FloatArray]  # markers (K,), coefficients (3·K + 3, 3)


@kernel
def fit_regression(
    history: History, marker: int, markers: IndexArray, horizons: IndexArray, settings: tuple[int, float]
) -> tuple[bool, FloatArray, FloatArray, FloatArray]:
    """How a live gap's marker moves with ``markers`` (K,), learnt on the measured ``history`` (a
    ring read in place, as in ``fit_live_model``): coefficients (3·K + 3, 3), the mean square
    error (H,) they would have made on each of ``horizons`` (H,) frames ahead, and the marker's
    velocity relative to the markers' centroid in the newest frame it was seen in (per frame,
    smoothed); False without the data, or when that newest frame does not give a velocity.

    A marker with no rigid partner (across a joint from the others) still moves as a function of
    them: from a frame where it was seen to ``h`` frames later, its step relative to their centroid
    is regressed (ridge ``ridge`` per row, on features scaled to unit mean square) on their steps
    relative to that centroid and on ``h`` times its own velocity relative to it then (per frame,
    smoothed as ``learn`` smooths velocities): the pairs are taken from up to ``starts`` frames of the history, at
    every horizon. The errors are cross-validated by stretches of time (each quarter of the pairs
    predicted by the fit on the other three), so they compare with the other predictions' scores,
    which are out of sample as a gap is.
    """
    positions, seen, written, kept = history.positions, history.valid, history.written, history.kept
    starts, ridge = settings
    capacity = positions.shape[0]
    count = markers.size
    width = 3 * count + 3
    horizon = horizons.size
    stride = max(1, (kept - horizons[horizon - 1]) // max(starts, 1))
    design = np.empty(((kept // stride + 1) * horizon, width))
    target = np.empty((design.shape[0], 3))
    row_horizon = np.empty(design.shape[0], dtype=np.intp)
    rows = 0
    velocity = np.zeros(3)
    moving = False
    step = np.empty(3)
    unused = np.empty(3 * count)
    for age in range(kept - 1, -1, -1):  # oldest first, the velocity following the marker's steps
        slot = (written - 1 - age) % capacity
        if not seen[slot, marker] or not _all_seen(seen[slot], markers):
            moving = False
            continue
        previous = (slot - 1) % capacity
        if age < kept - 1 and seen[previous, marker] and _all_seen(seen[previous], markers):
            _relative_steps((positions[previous], positions[slot]), marker, markers, (step, unused))
            for i in range(3):
                velocity[i] = 0.5 * velocity[i] + 0.5 * step[i] if moving else step[i]
            moving = True
        else:
            moving = False
        if not moving or age % stride != 0:
            continue
        for n in range(horizon):
            h = horizons[n]
            if h > age:
                break
            ahead = (slot + h) % capacity
            if not seen[ahead, marker] or not _all_seen(seen[ahead], markers):
                continue
            _relative_steps((positions[slot], positions[ahead]), marker, markers, (target[rows], design[rows]))
            for i in range(3):
                design[rows, 3 * count + i] = h * velocity[i]
            row_horizon[rows] = n
            rows += 1
    errors = np.full(horizon, np.inf)
    if rows < 2 * width or not moving:
        return False, np.zeros((width, 3)), errors, velocity
    scale = np.zeros(width)
    for r in range(rows):
        for f in range(width):
            scale[f] += design[r, f] ** 2 / rows
    scale = np.sqrt(scale) + 1e-9
    for r in range(rows):
        for f in range(width):
            design[r, f] /= scale[f]
    # Per fold (a quarter of the rows, contiguous in time), the moments its rows add: the fit left
    # without a fold is scored on it, so the errors are out of sample as a gap's prediction is.
    grams = np.zeros((_FOLDS, width, width))
    moments = np.zeros((_FOLDS, width, 3))
    for r in range(rows):
        fold = r * _FOLDS // rows
        for f in range(width):
            for g in range(f + 1):
                grams[fold, f, g] += design[r, f] * design[r, g]
            for j in range(3):
                moments[fold, f, j] += design[r, f] * target[r, j]
    squares = np.zeros(horizon)
    counts = np.zeros(horizon)
    coefficients = np.zeros((width, 3))
    for left_out in range(_FOLDS - 1, _FOLDS + 1):  # the newest fold left out, then none: the coefficients returned
        gram = np.zeros((width, width))
        solved = np.zeros((width, 3))
        for fold in range(_FOLDS):
            if fold != left_out:
                gram += grams[fold]
                solved += moments[fold]
        kept_rows = rows if left_out == _FOLDS else rows - (rows * (left_out + 1) // _FOLDS - rows * left_out // _FOLDS)
        for f in range(width):
            gram[f, f] += ridge * kept_rows
        _solve_positive_definite(gram, solved)
        if left_out == _FOLDS:
            coefficients = solved
            break
        for r in range(rows * left_out // _FOLDS, rows * (left_out + 1) // _FOLDS):
            for j in range(3):
                residual = target[r, j]
                for f in range(width):
                    residual -= design[r, f] * solved[f, j]
                squares[row_horizon[r]] += residual * residual
            counts[row_horizon[r]] += 1.0
    for f in range(width):
        for j in range(3):
            coefficients[f, j] /= scale[f]
    for n in range(horizon):
        if counts[n] > 0:
            errors[n] = squares[n] / counts[n]
    return True, coefficients, errors, velocity


@kernel
def regress(
    positions: FloatArray, valid: BoolArray, marker: int, regression: Regression, motion: tuple[FloatArray, FloatArray]
) -> tuple[bool, FloatArray]:
    """A live gap's ``marker`` predicted by its ``regression`` (``fit_regression``'s markers and
    coefficients) in this frame of ``positions`` (N, 3), or False when one of its markers is not
    seen: ``motion`` is every marker (N, 3) in the frame the gap's marker was last seen in, and
    its velocity relative to the markers' centroid there (``fit_regression``'s) times the frames since."""
    markers, coefficients = regression
    last, drift = motion
    if not _all_seen(valid, markers):
        return False, np.zeros(3)
    count = markers.size
    features = np.empty(3 * count)
    step = np.empty(3)
    _relative_steps((last, positions), marker, markers, (step, features))
    result = np.empty(3)
    for j in range(3):
        centre = 0.0
        for k in range(count):
            centre += (positions[markers[k], j] - last[markers[k], j]) / count
        result[j] = last[marker, j] + centre
        for f in range(3 * count):
            result[j] += features[f] * coefficients[f, j]
        for i in range(3):
            result[j] += drift[i] * coefficients[3 * count + i, j]
    return True, result


@kernel
def _all_seen(valid: BoolArray, columns: IndexArray) -> bool:
    """Whether every one of ``columns`` is seen in ``valid`` (N,)."""
    seen = True
    for k in range(columns.size):
        seen = seen and valid[columns[k]]
    return seen


@kernel
def _relative_steps(
    frames: tuple[FloatArray, FloatArray], marker: int, markers: IndexArray, out: tuple[FloatArray, FloatArray]
) -> None:
    """Into ``out``'s step (3,) the step of ``marker`` from one of ``frames`` (N, 3) to the other
    relative to the centroid of ``markers`` (K,), and into its features (3·K, at least) theirs."""
    before, after = frames
    step, features = out
    count = markers.size
    for i in range(3):
        centre = 0.0
        for k in range(count):
            centre += (after[markers[k], i] - before[markers[k], i]) / count
        step[i] = after[marker, i] - before[marker, i] - centre
        for k in range(count):
            features[3 * k + i] = after[markers[k], i] - before[markers[k], i] - centre


@kernel
def rank_donors(
    marker: int, candidates: IndexArray, valid: BoolArray, state: Statistics, count: int
) -> tuple[IndexArray, FloatArray, int]:
    """A live gap's usable donor candidates, most rigid first, their distance spreads and how
    many of them to take (``donor_count`` of ``count``).

    Usable: seen now and in the frame the marker was last seen in; ``state`` as in ``learn``.
    """
    mean_distance, mean_square_distance = state.mean_distance, state.mean_square_distance
    reference, reference_valid = state.reference, state.reference_valid
    usable = np.empty(candidates.size, dtype=np.intp)
    found = 0
    for candidate in candidates:
        if valid[candidate] and reference_valid[marker, candidate]:
            usable[found] = candidate
            found += 1
    usable = usable[:found]
    spread = np.empty(found)
    for k in range(found):
        mean = mean_distance[marker, usable[k]]
        spread[k] = np.sqrt(max(mean_square_distance[marker, usable[k]] - mean * mean, 0.0))
    for k in range(1, found):  # insertion sort, stable (ties keep the candidates' order): a dozen at most
        j = k
        while j > 0 and spread[j - 1] > spread[j]:
            spread[j - 1], spread[j] = spread[j], spread[j - 1]
            usable[j - 1], usable[j] = usable[j], usable[j - 1]
            j -= 1
    places = np.empty((found, 3))
    for k in range(found):
        for i in range(3):
            places[k, i] = reference[marker, usable[k], i]
    return usable, spread, donor_count(places, count) if found >= 3 else found


@kernel
def donor_count(points: FloatArray, count: int) -> int:
    """How many of the candidates at ``points`` (R, 3), best first, to take as donors: ``count``,
    and more while they lie close to one line, which would leave the rotation about it unknown.

    Close to a line: the second singular value of the centred points is under ``_MIN_FLATNESS``
    of the first, that is the second eigenvalue of their scatter under its square of the first.
    """
    chosen: int = min(count, points.shape[0])
    while chosen < points.shape[0]:
        centre = np.zeros(3)
        for k in range(chosen):
            for i in range(3):
                centre[i] += points[k, i] / chosen
        scatter = np.zeros((3, 3))
        for k in range(chosen):
            for i in range(3):
                for j in range(3):
                    scatter[i, j] += (points[k, i] - centre[i]) * (points[k, j] - centre[j])
        largest, second = _two_largest_eigenvalues(scatter)
        if second >= _MIN_FLATNESS * _MIN_FLATNESS * largest:
            break
        chosen += 1
    return chosen


@kernel
def _two_largest_eigenvalues(symmetric: FloatArray) -> tuple[float, float]:
    """The largest two eigenvalues of a symmetric 3×3 matrix, in closed form (Smith's trigonometric solution)."""
    a = symmetric
    off = a[0, 1] ** 2 + a[0, 2] ** 2 + a[1, 2] ** 2
    mean = (a[0, 0] + a[1, 1] + a[2, 2]) / 3.0
    deviation = (a[0, 0] - mean) ** 2 + (a[1, 1] - mean) ** 2 + (a[2, 2] - mean) ** 2 + 2.0 * off
    if deviation <= 0.0:
        return mean, mean
    p = np.sqrt(deviation / 6.0)
    b00, b11, b22 = (a[0, 0] - mean) / p, (a[1, 1] - mean) / p, (a[2, 2] - mean) / p
    b01, b02, b12 = a[0, 1] / p, a[0, 2] / p, a[1, 2] / p
    half_determinant = 0.5 * (
        b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02)
    )
    angle = np.arccos(min(1.0, max(-1.0, half_determinant))) / 3.0
    largest = mean + 2.0 * p * np.cos(angle)
    smallest = mean + 2.0 * p * np.cos(angle + 2.0 * np.pi / 3.0)
    return largest, 3.0 * mean - largest - smallest


@kernel
def distance_spread(
    positions: FloatArray, valid: BoolArray, marker: int, columns: IndexArray, frames: tuple[int, int]
) -> FloatArray:
    """Per column, the standard deviation of its distance to ``marker`` over ``frames`` (start,
    stop) of a take (positions (T, N, 3), valid (T, N)), in the frames where both are seen (0 if none)."""
    start, stop = frames
    spread = np.empty(columns.size)
    for c in range(columns.size):
        column = columns[c]
        seen = 0
        total = 0.0
        for t in range(start, stop):
            if valid[t, column] and valid[t, marker]:
                seen += 1
                total += _distance(positions, t, (column, marker))
        mean = total / max(seen, 1)
        squares = 0.0
        for t in range(start, stop):
            if valid[t, column] and valid[t, marker]:
                squares += (_distance(positions, t, (column, marker)) - mean) ** 2
        spread[c] = np.sqrt(squares / max(seen, 1))
    return spread


@kernel
def _distance(positions: FloatArray, frame: int, pair: tuple[int, int]) -> float:
    """The distance between two markers ``pair`` in one ``frame`` of positions (T, N, 3)."""
    first, second = pair
    square = 0.0
    for i in range(3):
        square += (positions[frame, first, i] - positions[frame, second, i]) ** 2
    distance: float = np.sqrt(square)
    return distance


@functools.cache
def warm_up_live() -> None:
    """Compile the live filler's kernels (or load them from the cache), once per process, so that
    the first frame with a gap does not stall; the offline kernels compile on first use."""
    count = 6
    positions = np.eye(count, 3) + np.arange(count * 3).reshape(count, 3) * 0.01
    valid = np.ones(count, dtype=bool)
    square = np.zeros((count, count))
    seen = np.zeros((count, count), dtype=bool)
    state = Statistics(
        square, square.copy(), seen, np.zeros((count, count), dtype=np.int64), np.zeros((count, count, 3)), seen.copy()
    )
    motion = Motion(np.zeros((count, 3)), np.zeros((count, 3)), np.zeros(count, dtype=bool),
                    np.zeros(count, dtype=np.int64))  # fmt: skip
    learn(positions, valid, Rates(0.1, 0.01), state, motion)
    rank_donors(5, np.arange(5), valid, state, 3)
    donors = np.arange(3)
    donor_set = (donors, positions[donors], np.ones(3))
    neighbours = np.arange(3, 5)
    history = History(np.repeat(positions[None], 8, axis=0), np.ones((8, count), dtype=bool), 8, 8)
    fit_live_model(history, 5, donor_set, (neighbours, positions), (1.0, 8))  # too few frames: no model
    horizon_errors(history, 5, donor_set, np.arange(1, 3), 4)
    _, coefficients, _, _ = fit_regression(history, 5, neighbours, np.arange(1, 3), (4, 0.1))  # too few rows
    regress(positions, valid, 5, (neighbours, coefficients), (positions, np.zeros(3)))
    predict(positions, valid, donor_set, positions[5], (neighbours, np.zeros((3 * neighbours.size, 3)), np.zeros(3)))

"""Compiled loops of the gap fill (rigidity statistics, per-marker predictions, deformation fits); no policy.

``capd.processing.fill`` decides what to fill and with which donors; these kernels do its
per-frame and per-gap arithmetic on tens of markers, where numpy's per-call overhead would
cost more than the arithmetic itself.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from capd.frame import BoolArray, FloatArray
from capd.jit import kernel
from capd.processing.rigid import fit_into, fit_points, rotate, rotate_back

IndexArray = npt.NDArray[np.intp]
IntArray = npt.NDArray[np.int64]
DonorSet = tuple[IndexArray, FloatArray, FloatArray]  # columns, reference places (D, 3), weights
Model = tuple[IndexArray, FloatArray, FloatArray]  # neighbours, linear (3·M, 3), constant (3,)

RIDGE = 1e-4  # of a deformation fit, per frame, on standardised features


@kernel
def learn(
    positions: FloatArray,
    valid: BoolArray,
    rates: tuple[float, float],
    state: tuple[FloatArray, FloatArray, BoolArray, FloatArray, BoolArray],
    motion: tuple[FloatArray, FloatArray, BoolArray, IntArray],
) -> None:
    """Fold one frame into a live filler's state, in place; ``rates``: (alpha, frame period).

    ``state``: running mean distance and mean square distance per marker pair (exponential,
    rate alpha; a pair seen for the first time takes its value), whether each pair was
    seen, and per marker every position (and validity) of the frame it was last seen in.
    ``motion``: last seen positions, smoothed velocities and whether each has one, and frames
    missing (0 for the markers seen now).
    """
    alpha, dt = rates
    mean_distance, mean_square_distance, pair_seen, reference, reference_valid = state
    last_position, velocity, has_velocity, frames_missing = motion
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
            rate = alpha if pair_seen[i, j] else 1.0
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
        reference[i] = positions
        reference_valid[i] = valid
        last_position[i] = positions[i]


@kernel
def local_place(positions: FloatArray, frame: tuple[FloatArray, FloatArray], model: Model) -> FloatArray:
    """A deformation model's place (3,) of its marker in the donor ``frame`` (R, t) of ``positions``
    (N, 3): with ``model`` (neighbours, linear, constant), ``constant`` plus ``linear`` (3·M, 3)
    times the neighbours' places in that frame, flattened."""
    rotation, translation = frame
    neighbours, linear, constant = model
    place = constant.copy()
    for k in range(neighbours.size):
        feature = rotate_back(rotation, positions[neighbours[k]] - translation)
        for i in range(3):
            for j in range(3):
                place[j] += feature[i] * linear[3 * k + i, j]
    return place


@kernel
def local_places(positions: FloatArray, frames: tuple[FloatArray, FloatArray], model: Model) -> FloatArray:
    """``local_place`` in every frame of ``positions`` (T, N, 3), with ``frames`` R (T, 3, 3) and t (T, 3)."""
    rotations, translations = frames
    places = np.empty((positions.shape[0], 3))
    for t in range(positions.shape[0]):
        places[t] = local_place(positions[t], (rotations[t], translations[t]), model)
    return places


@kernel
def predict(
    positions: FloatArray, valid: BoolArray, donor_set: DonorSet, anchor: FloatArray, model: Model
) -> tuple[bool, FloatArray]:
    """A live gap's marker in world coordinates, or False when a donor is not seen in this frame.

    The rigid motion of the donors (``donor_set``: columns, where they were when the marker,
    then at ``anchor``, was last seen, and weights) to this frame carries ``anchor`` along.
    With a deformation model (``model``: neighbours, linear, constant; no neighbours for none) whose neighbours
    are all seen, the result is the average of both predictions: their errors are loosely
    correlated, so the average beats either alone (median and tail, bench/gapfill.py).
    """
    donors, source, weights = donor_set
    for k in range(donors.size):
        if not valid[donors[k]]:
            return False, np.zeros(3)
    rotation, translation = fit_points(source, positions, donors, weights)
    rigid = rotate(rotation, anchor) + translation
    neighbours = model[0]
    if neighbours.size == 0:
        return True, rigid
    for k in range(neighbours.size):
        if not valid[neighbours[k]]:
            return True, rigid
    modelled = rotate(rotation, local_place(positions, (rotation, translation), model)) + translation
    return True, 0.5 * (rigid + modelled)


@kernel
def fit_deformation(
    history: FloatArray, marker: int, donor_set: DonorSet, neighbours: IndexArray, recency: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The deformation model (linear (3·M, 3), constant (3,)) of ``marker`` learnt on ``history`` (T, N, 3).

    ``donor_set``: donor columns, their reference places (D, 3) that define the donor frame and
    their weights. In each frame the marker's place in the donor frame is regressed on its
    ``neighbours``' places there (standardised, ridge ``RIDGE`` per frame, frames weighed by
    ``recency``), and the standardisation is folded into the returned coefficients.
    """
    donors, reference, weights = donor_set
    count = history.shape[0]
    width = 3 * neighbours.size
    design = np.empty((count, width + 1))
    target = np.empty((count, 3))
    frame = (np.empty((3, 3)), np.empty(3))
    rotation, translation = frame
    for t in range(count):
        fit_into(reference, history[t], donors, weights, frame)
        for k in range(neighbours.size + 1):
            point = history[t, marker] if k == neighbours.size else history[t, neighbours[k]]
            for i in range(3):
                place = 0.0
                for j in range(3):
                    place += rotation[j, i] * (point[j] - translation[j])
                if k == neighbours.size:
                    target[t, i] = place
                else:
                    design[t, 3 * k + i] = place
    mean = np.empty(width)
    scale = np.empty(width)
    for f in range(width):
        mean[f] = design[:, f].mean()
        scale[f] = design[:, f].std() + 1e-6
        design[:, f] = (design[:, f] - mean[f]) / scale[f]
    design[:, width] = 1.0
    gram = RIDGE * count * np.eye(width + 1)
    moments = np.zeros((width + 1, 3))
    for t in range(count):
        for f in range(width + 1):
            weighted = design[t, f] * recency[t]
            for g in range(width + 1):
                gram[f, g] += weighted * design[t, g]
            for j in range(3):
                moments[f, j] += weighted * target[t, j]
    coefficients = np.linalg.solve(gram, moments)
    linear = np.empty((width, 3))
    constant = coefficients[width].copy()
    for f in range(width):
        for j in range(3):
            linear[f, j] = coefficients[f, j] / scale[f]
            constant[j] -= mean[f] * linear[f, j]
    return linear, constant


def warm_up() -> None:
    """Compile these kernels now (from the on-disk cache when there is one) rather than on first use."""
    count = 6
    positions = np.eye(count, 3) + np.arange(count * 3).reshape(count, 3) * 0.01
    valid = np.ones(count, dtype=bool)
    square = np.zeros((count, count))
    seen = np.zeros((count, count), dtype=bool)
    state = (square, square.copy(), seen, np.zeros((count, count, 3)), seen.copy())
    motion = (np.zeros((count, 3)), np.zeros((count, 3)), np.zeros(count, dtype=bool), np.zeros(count, dtype=np.int64))
    learn(positions, valid, (0.1, 0.01), state, motion)
    donors = np.arange(3)
    donor_set = (donors, positions[donors], np.ones(3))
    neighbours = np.arange(3, 5)
    history = np.repeat(positions[None], 8, axis=0)
    linear, constant = fit_deformation(history, 5, donor_set, neighbours, np.ones(8))
    model = (neighbours, linear, constant)
    predict(positions, valid, donor_set, positions[5], model)
    local_places(history, (np.repeat(np.eye(3)[None], 8, axis=0), np.zeros((8, 3))), model)

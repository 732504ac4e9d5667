"""Rigid-body solving: 6-DOF poses of marker clusters (props, a head); no tracking state here.

A ``RigidBody`` is a cluster of markers at known positions in its own frame; ``RigidBody.solve``
finds which of the unlabelled points are its markers by their pairwise distances, then fits the
pose with the shared weighted Kabsch fit (``capd.processing.rigid``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from capd.frame import FloatArray
from capd.processing.rigid import kabsch


@dataclass(frozen=True)
class Pose:
    """A rigid body's pose: world position (3,), scalar-last quaternion (4,), fit residual (m)."""

    position: FloatArray
    quaternion: FloatArray
    residual: float
    markers: np.ndarray  # for each body marker, the index of the point used, -1 if unseen


@dataclass(frozen=True)
class RigidBody:
    """Markers at fixed positions (M, 3) in the body's own frame (metres)."""

    name: str
    markers: FloatArray
    tolerance_m: float = 0.004  # how far a pairwise distance may differ from the body's

    def __post_init__(self) -> None:
        if len(self.markers) < 3:
            raise ValueError(f"rigid body {self.name!r} needs at least 3 markers")
        distances = np.linalg.norm(self.markers[:, None] - self.markers[None], axis=2)
        object.__setattr__(self, "_distances", distances)

    @property
    def distances(self) -> FloatArray:
        found: FloatArray = self.__dict__["_distances"]
        return found

    def solve(self, points: FloatArray, min_markers: int = 3) -> Pose | None:
        """The body's pose from unlabelled points (P, 3), or None when it is not among them."""
        candidates = _assignments(self.distances, points, self.tolerance_m, min_markers)
        best: Pose | None = None
        for assignment in candidates:
            seen = assignment >= 0
            rotation, translation = kabsch(self.markers[seen], points[assignment[seen]])
            fitted = self.markers[seen] @ rotation.T + translation
            residual = float(np.sqrt(np.mean(np.sum((fitted - points[assignment[seen]]) ** 2, axis=1))))
            if best is None or (seen.sum(), -residual) > ((best.markers >= 0).sum(), -best.residual):
                best = Pose(translation, Rotation.from_matrix(rotation).as_quat(), residual, assignment)
        return best


def _assignments(body: FloatArray, points: FloatArray, tolerance: float, min_markers: int) -> list[np.ndarray]:
    """Every assignment of points to body markers (index or -1) whose pairwise distances agree
    with the body's within ``tolerance``, using as many markers as any assignment can."""
    count = len(body)
    if len(points) < min_markers:
        return []
    observed = np.linalg.norm(points[:, None] - points[None], axis=2)
    found: list[np.ndarray] = []
    for used in range(min(count, len(points)), min_markers - 1, -1):
        for subset in itertools.combinations(range(count), used):
            _extend(body, observed, tolerance, subset, [], found, count)
        if found:
            return found
    return found


def _extend(  # noqa: PLR0917 - a recursive search passing its state down
    body: FloatArray,
    observed: FloatArray,
    tolerance: float,
    subset: tuple[int, ...],
    chosen: list[int],
    found: list[np.ndarray],
    count: int,
) -> None:
    depth = len(chosen)
    if depth == len(subset):
        assignment = np.full(count, -1, dtype=np.int64)
        assignment[list(subset)] = chosen
        found.append(assignment)
        return
    marker = subset[depth]
    for point in range(len(observed)):
        if point in chosen:
            continue
        if all(abs(observed[point, chosen[k]] - body[marker, subset[k]]) < tolerance for k in range(depth)):
            _extend(body, observed, tolerance, subset, [*chosen, point], found, count)

"""Rigid-body solving: 6-DOF poses of marker clusters (props, a head); no tracking state here.

A ``RigidBody`` is a cluster of markers at known positions in its own frame; ``RigidBody.solve``
finds which of the unlabelled points are its markers by their pairwise distances, then fits the
pose with the shared weighted Kabsch fit (``capd.processing.rigid``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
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


def refine(body: RigidBody, pose: Pose, centres: FloatArray, directions: list[FloatArray], views: np.ndarray) -> Pose:
    """``pose`` adjusted so the body's markers lie closest (in angle) to the rays that saw them.

    ``views`` (M, C) holds, per body marker and camera, the index of its blob among that camera's
    ``directions`` (-1 where unseen). Fitting the rays directly, rather than the triangulated
    points, uses every camera's view at its own precision.
    """
    marker, camera = np.nonzero(views >= 0)
    if len(marker) < 4:
        return pose
    observed = np.stack([directions[c][views[m, c]] for m, c in zip(marker, camera, strict=True)])
    local = body.markers[marker]
    origin = centres[camera]

    def residual(params: FloatArray) -> FloatArray:
        world = Rotation.from_rotvec(params[:3]).apply(local) + params[3:]
        towards = world - origin
        towards /= np.linalg.norm(towards, axis=1, keepdims=True)
        miss: FloatArray = np.cross(towards, observed).ravel()
        return miss

    start = np.concatenate([Rotation.from_quat(pose.quaternion).as_rotvec(), pose.position])
    fit = least_squares(residual, start, method="lm")
    return Pose(fit.x[3:], Rotation.from_rotvec(fit.x[:3]).as_quat(), pose.residual, pose.markers)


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

"""Triangulation of matched rays into 3-D points with residuals; pure math, no matching here.

A point seen by several cameras is the point nearest (least squares) to their rays, weighted by
the inverse square of its depth in each camera so that the fit approximates the reprojection
error in pixels rather than favouring far cameras. The residual is the RMS distance (metres)
from the point to its rays. A point whose rays disagree can drop its worst ray (the one passing
farthest from it) and be solved again: a blob of two merged markers pulls its ray off both.
"""

from __future__ import annotations

import math

import numpy as np

from capd.frame import BoolArray, FloatArray
from capd.jit import kernel


def triangulate(
    centres: FloatArray,
    directions: FloatArray,
    mask: BoolArray,
    *,
    outlier_m: float = math.inf,
    drops: int = 0,
) -> tuple[FloatArray, FloatArray]:
    """Points (M, 3) and residuals (M,) from rays: ``centres`` (C, 3) of the cameras,
    ``directions`` (M, C, 3) unit vectors and ``mask`` (M, C) saying which rays exist.

    A point whose residual exceeds ``outlier_m`` with three rays or more drops its worst ray and
    is solved again, at most ``drops`` times; ``mask`` is updated in place to the rays kept.
    Points with fewer than two rays come back as NaN with an infinite residual.
    """
    points = np.empty((len(directions), 3))
    residual = np.empty(len(directions))
    rays = (np.ascontiguousarray(centres, dtype=np.float64), np.ascontiguousarray(directions, dtype=np.float64))
    triangulate_rays(rays, mask, float(outlier_m), np.int64(drops), (points, residual))
    return points, residual


@kernel
def triangulate_rays(
    rays: tuple[FloatArray, FloatArray],
    mask: BoolArray,
    outlier_m: float,
    drops: np.int64,
    out: tuple[FloatArray, FloatArray],
) -> None:
    """``triangulate`` as a kernel (for other kernels too): ``rays`` are the camera centres and
    the directions, ``out`` the points and residuals it writes (and ``mask``, the rays kept)."""
    centres, directions = rays
    points, residual = out
    cameras = centres.shape[0]
    weights = np.empty(cameras)
    for m in range(directions.shape[0]):
        for attempt in range(drops + 1):
            count = 0
            for c in range(cameras):
                weights[c] = 1.0 if mask[m, c] else 0.0
                count += mask[m, c]
            if count < 2:
                points[m, :] = np.nan
                residual[m] = np.inf
                break
            _solve(centres, directions[m], weights, points[m])
            # One reweighting pass: rays from far cameras count by their angular (pixel) error.
            for c in range(cameras):
                if mask[m, c]:
                    along = 0.0
                    for j in range(3):
                        along += directions[m, c, j] * (points[m, j] - centres[c, j])
                    depth = max(along, 1e-3)
                    weights[c] = 1.0 / (depth * depth)
            _solve(centres, directions[m], weights, points[m])
            total = 0.0
            worst = -1
            worst_square = -1.0
            for c in range(cameras):
                if mask[m, c]:
                    square = _square_distance_to_ray(points[m], centres[c], directions[m, c])
                    total += square
                    if square > worst_square:
                        worst, worst_square = c, square
            residual[m] = math.sqrt(total / count)
            if attempt == drops or count < 3 or not residual[m] > outlier_m:
                break
            mask[m, worst] = False


@kernel
def _square_distance_to_ray(point: FloatArray, centre: FloatArray, direction: FloatArray) -> float:
    along = 0.0
    for j in range(3):
        along += direction[j] * (point[j] - centre[j])
    square = 0.0
    for j in range(3):
        perpendicular = point[j] - centre[j] - along * direction[j]
        square += perpendicular * perpendicular
    return square


@kernel
def _solve(centres: FloatArray, directions: FloatArray, weights: FloatArray, point: FloatArray) -> None:
    """The point nearest to the weighted rays (``directions`` (C, 3) from ``centres``), into ``point``."""
    # Sum over rays of w (I - d d^T) x = w (I - d d^T) c: a symmetric 3x3 system, solved by its
    # adjugate. A tiny ridge keeps it solvable when the rays are few and parallel.
    a00 = a01 = a02 = a11 = a12 = a22 = 1e-12
    b0 = b1 = b2 = 0.0
    for c in range(centres.shape[0]):
        w = weights[c]
        if w == 0.0:
            continue
        dx, dy, dz = directions[c, 0], directions[c, 1], directions[c, 2]
        cx, cy, cz = centres[c, 0], centres[c, 1], centres[c, 2]
        a00 += w * (1.0 - dx * dx)
        a11 += w * (1.0 - dy * dy)
        a22 += w * (1.0 - dz * dz)
        a01 -= w * dx * dy
        a02 -= w * dx * dz
        a12 -= w * dy * dz
        along = dx * cx + dy * cy + dz * cz
        b0 += w * (cx - along * dx)
        b1 += w * (cy - along * dy)
        b2 += w * (cz - along * dz)
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    determinant = a00 * c00 + a01 * c01 + a02 * c02
    point[0] = (c00 * b0 + c01 * b1 + c02 * b2) / determinant
    point[1] = (c01 * b0 + c11 * b1 + c12 * b2) / determinant
    point[2] = (c02 * b0 + c12 * b1 + c22 * b2) / determinant

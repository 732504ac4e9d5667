"""Triangulation of matched rays into 3-D points with residuals; pure math, no matching here.

A point seen by several cameras is the point nearest (least squares) to their rays, weighted by
the inverse square of its depth in each camera so that the fit approximates the reprojection
error in pixels rather than favouring far cameras. The residual is the RMS distance (metres)
from the point to its rays.
"""

from __future__ import annotations

import numpy as np

from capd.frame import BoolArray, FloatArray


def triangulate(centres: FloatArray, directions: FloatArray, mask: BoolArray) -> tuple[FloatArray, FloatArray]:
    """Points (M, 3) and residuals (M,) from rays: ``centres`` (C, 3) of the cameras,
    ``directions`` (M, C, 3) unit vectors and ``mask`` (M, C) saying which rays exist.

    Points with fewer than two rays come back as NaN with an infinite residual.
    """
    weights = mask.astype(float)
    points = _solve(centres, directions, weights)
    # One reweighting pass: rays from far cameras count by their angular (pixel) error.
    depth = np.einsum("mcj,mcj->mc", points[:, None, :] - centres[None, :, :], directions)
    depth = np.where(depth > 1e-3, depth, 1e-3)
    points = _solve(centres, directions, weights / (depth * depth))
    residual = ray_distances(points, centres, directions)
    count = weights.sum(axis=1)
    rms = np.sqrt((residual * residual * weights).sum(axis=1) / np.maximum(count, 1.0))
    bad = count < 2
    points[bad] = np.nan
    rms[bad] = np.inf
    return points, rms


def ray_distances(points: FloatArray, centres: FloatArray, directions: FloatArray) -> FloatArray:
    """Distance (M, C) from each point (M, 3) to each of its rays (M, C, 3) from ``centres``."""
    offset = points[:, None, :] - centres[None, :, :]
    along = np.einsum("mcj,mcj->mc", offset, directions)
    perpendicular = offset - along[..., None] * directions
    return np.linalg.norm(perpendicular, axis=2)  # type: ignore[no-any-return]


def _solve(centres: FloatArray, directions: FloatArray, weights: FloatArray) -> FloatArray:
    # Sum over rays of w (I - d d^T) x = w (I - d d^T) c, a 3x3 system per point.
    eye = np.eye(3)
    projector = eye[None, None] - directions[..., :, None] * directions[..., None, :]
    weighted = projector * weights[..., None, None]
    # A tiny ridge keeps the systems of unseen points (all weights zero) solvable; the caller
    # marks points with fewer than two rays as missing.
    lhs = weighted.sum(axis=1) + 1e-12 * eye
    rhs = np.einsum("mcij,cj->mi", weighted, centres)
    points: FloatArray = np.linalg.solve(lhs, rhs[..., None])[..., 0]
    return points

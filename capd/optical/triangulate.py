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
    centre_along = np.einsum("mcj,cj->mc", directions, centres)  # each camera's centre along its rays
    points = _solve(centres, directions, weights, centre_along)
    # One reweighting pass: rays from far cameras count by their angular (pixel) error.
    depth = np.fmax(_along(points, directions, centre_along), 1e-3)
    points = _solve(centres, directions, weights / (depth * depth), centre_along)
    offset = points[:, None, :] - centres[None, :, :]
    perpendicular = offset - _along(points, directions, centre_along)[..., None] * directions
    square = np.einsum("mcj,mcj->mc", perpendicular, perpendicular)
    count = weights.sum(axis=1)
    rms = np.sqrt((square * weights).sum(axis=1) / np.maximum(count, 1.0))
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


def _along(points: FloatArray, directions: FloatArray, centre_along: FloatArray) -> FloatArray:
    """How far along each of its rays (M, C) each point (M, 3) lies from the ray's camera."""
    along: FloatArray = (directions @ points[:, :, None])[..., 0] - centre_along
    return along


_EYE = np.eye(3)


def _solve(centres: FloatArray, directions: FloatArray, weights: FloatArray, centre_along: FloatArray) -> FloatArray:
    # Sum over rays of w (I - d d^T) x = w (I - d d^T) c, a 3x3 system per point, as
    # (sum w) I - sum w d d^T on the left and sum w c - sum w (d . c) d on the right.
    weighted = directions * weights[..., None]
    # A tiny ridge keeps the systems of unseen points (all weights zero) solvable; the caller
    # marks points with fewer than two rays as missing.
    total = weights.sum(axis=1) + 1e-12
    lhs = total[:, None, None] * _EYE - weighted.transpose(0, 2, 1) @ directions
    rhs = weights @ centres - (centre_along[:, None, :] @ weighted)[:, 0]
    points: FloatArray = np.linalg.solve(lhs, rhs[..., None])[..., 0]
    return points

"""Rigid-body fits of point sets (weighted Kabsch), batched over frames; no knowledge of markers or SDFs."""

from __future__ import annotations

import numpy as np

from capd.frame import FloatArray


def kabsch(source: FloatArray, target: FloatArray, weights: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
    """The rotation R and translation t that best map ``source`` points onto ``target`` points.

    ``source`` and ``target`` are (..., K, 3) with K >= 3 non-collinear points; ``weights`` (K,)
    or (..., K). Returns R (..., 3, 3) and t (..., 3) with ``target ≈ source @ R.T + t``.
    """
    if source.ndim == 2:
        return _kabsch_one(source, target, np.ones(len(source)) if weights is None else weights)
    if weights is None:
        weights = np.ones(source.shape[:-1])
    w = np.broadcast_to(weights, source.shape[:-1])[..., None]
    total = w.sum(axis=-2)
    source_centre = (w * source).sum(axis=-2) / total
    target_centre = (w * target).sum(axis=-2) / total
    a = source - source_centre[..., None, :]
    b = target - target_centre[..., None, :]
    covariance = np.einsum("...ki,...kj->...ij", w * a, b)
    u, _, vt = np.linalg.svd(covariance)
    d = np.sign(np.linalg.det(np.einsum("...ij,...jk->...ik", u, vt)))
    correction = np.ones(covariance.shape[:-1])
    correction[..., 2] = np.where(d == 0, 1.0, d)
    rotation = np.einsum("...ji,...j,...kj->...ik", vt, correction, u)
    translation: FloatArray = target_centre - np.einsum("...ij,...j->...i", rotation, source_centre)
    return rotation, translation


def _kabsch_one(source: FloatArray, target: FloatArray, weights: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``kabsch`` for one point set, without the batch machinery (the live fill's hot path)."""
    share = weights / weights.sum()
    source_centre = share @ source
    target_centre = share @ target
    covariance = ((source - source_centre) * share[:, None]).T @ (target - target_centre)
    u, _, vt = np.linalg.svd(covariance)
    if np.linalg.det(u @ vt) < 0:
        vt[2] *= -1.0
    rotation: FloatArray = (u @ vt).T
    translation: FloatArray = target_centre - rotation @ source_centre
    return rotation, translation


def apply(rotation: FloatArray, translation: FloatArray, points: FloatArray) -> FloatArray:
    """Map ``points`` (..., 3) by R (..., 3, 3) and t (..., 3)."""
    mapped: FloatArray = np.einsum("...ij,...j->...i", rotation, points) + translation
    return mapped

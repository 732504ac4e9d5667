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
    w = np.broadcast_to(weights, source.shape[:-1])
    share = (w / w.sum(axis=-1, keepdims=True))[..., None, :]  # (..., 1, K)
    source_centre = share @ source  # (..., 1, 3)
    target_centre = share @ target
    covariance = np.swapaxes((source - source_centre) * np.swapaxes(share, -1, -2), -1, -2) @ (target - target_centre)
    rotation = _best_rotations(covariance)
    translation: FloatArray = (target_centre - source_centre @ np.swapaxes(rotation, -1, -2))[..., 0, :]
    return rotation, translation


def _best_rotations(covariance: FloatArray) -> FloatArray:
    """The rotations R (..., 3, 3) maximising trace(R·H) for covariances H = Σ w·a·bᵀ (..., 3, 3).

    With H = U·S·Vᵀ, Kabsch's R = V·diag(1, 1, d)·Uᵀ is v₁u₁ᵀ + v₂u₂ᵀ + (v₁×v₂)(u₁×u₂)ᵀ: only the
    two leading singular pairs are needed (a planar donor set has no third), and the cross
    products give the reflection correction d for free. V comes from the symmetric eigenproblem
    of HᵀH, about twice as fast as a batched SVD of 3×3 matrices, and uᵢ = H·vᵢ normalised.
    Point sets on a line (no second pair) go to the SVD.
    """
    _, vectors = np.linalg.eigh(np.swapaxes(covariance, -1, -2) @ covariance)  # ascending eigenvalues
    v1, v2 = vectors[..., :, 2], vectors[..., :, 1]
    u1 = (covariance @ v1[..., None])[..., 0]
    u2 = (covariance @ v2[..., None])[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):  # a line's u₂ is zero: NaN, then the SVD
        u1 /= np.sqrt(np.sum(u1 * u1, axis=-1, keepdims=True))
        u2 -= np.sum(u1 * u2, axis=-1, keepdims=True) * u1
        u2 /= np.sqrt(np.sum(u2 * u2, axis=-1, keepdims=True))
    v3, u3 = np.cross(v1, v2), np.cross(u1, u2)
    rotation: FloatArray = (
        v1[..., :, None] * u1[..., None, :] + v2[..., :, None] * u2[..., None, :] + v3[..., :, None] * u3[..., None, :]
    )
    collinear = ~np.isfinite(rotation).all(axis=(-1, -2))
    if collinear.any():
        u, _, vt = np.linalg.svd(covariance[collinear])
        reflected = np.linalg.det(u @ vt) < 0.0
        vt[reflected, 2, :] *= -1.0
        rotation[collinear] = np.swapaxes(u @ vt, -1, -2)
    return rotation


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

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
        return FixedSource(source, np.ones(len(source)) if weights is None else weights).fit(target)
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
    v3, u3 = cross(v1, v2), cross(u1, u2)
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


class FixedSource:
    """One source point set (K, 3) fitted onto many targets: ``kabsch`` with the source's side
    (weighted centre, weighted centred points) computed once, as a live gap keeps its donors."""

    def __init__(self, source: FloatArray, weights: FloatArray) -> None:
        self.share: FloatArray = weights / weights.sum()
        self.centre: FloatArray = self.share @ source
        # Σ shareₖ·(sₖ − centre) = 0, so the covariance needs no centring of the target.
        self.weighted_centred: FloatArray = ((source - self.centre) * self.share[:, None]).T

    def fit(self, target: FloatArray) -> tuple[FloatArray, FloatArray]:
        """R (3, 3) and t (3,) with ``target ≈ source @ R.T + t``."""
        u, _, vt = np.linalg.svd(self.weighted_centred @ target)
        rotation: FloatArray = u @ vt
        if np.linalg.det(rotation) < 0:
            vt[2] *= -1.0
            rotation = u @ vt
        rotation = rotation.T
        translation: FloatArray = self.share @ target - rotation @ self.centre
        return rotation, translation


def cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Cross products of vectors (..., 3), about twice as fast as ``np.cross`` on small batches."""
    result: FloatArray = np.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )
    return result


def apply(rotation: FloatArray, translation: FloatArray, points: FloatArray) -> FloatArray:
    """Map ``points`` (..., 3) by R (..., 3, 3) and t (..., 3)."""
    mapped: FloatArray = np.einsum("...ij,...j->...i", rotation, points) + translation
    return mapped

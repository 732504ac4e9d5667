"""Rigid-body fits of point sets (weighted Kabsch, compiled), one or many frames; no knowledge of markers or SDFs.

The fit is Horn's: the best rotation is the unit quaternion that is the leading eigenvector of
a symmetric 4×4 matrix built from the weighted cross-covariance (``rotation_of``). That takes
a couple of hundred flops per frame, so one fit costs a fraction of a microsecond compiled,
where numpy's 3×3 SVD or eigh cost several microseconds of call overhead alone; it always
yields a proper rotation (no reflection case), and a planar point set needs nothing special.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from capd.frame import FloatArray
from capd.jit import kernel

Quaternion = tuple[float, float, float, float]  # (w, x, y, z): scalar first, as in Horn's matrix

_NEWTON_STEPS = 50  # from the Frobenius bound Newton needs 5-10; the cap only bounds bad input
_NEWTON_TOLERANCE = 1e-14  # relative step at which the largest eigenvalue counts as found
_DEGENERATE = 1e-9  # adjugate scale (product of eigenvalue gaps, relative) below which Jacobi takes over
_JACOBI_SWEEPS = 12  # a 4×4 symmetric matrix converges in 3-5; the cap only bounds bad input
_JACOBI_TOLERANCE = 1e-30  # off-diagonal energy, relative to the matrix's, that counts as diagonal


@kernel
def _quaternion_of(covariance: tuple[float, float, float, float, float, float, float, float, float]) -> Quaternion:
    """The unit quaternion (w, x, y, z) that best maps centred source points a onto centred
    target points b, from their weighted cross-covariance H = Σ w·a·bᵀ (row by row): Horn's method.

    The quaternion is the eigenvector of Horn's symmetric, traceless 4×4 matrix N for its
    largest eigenvalue λ: λ is the largest root of det(N − λI) = λ⁴ + c₂λ² + c₁λ + c₀
    (c₂ = −2·ΣH², c₁ = −8·det H, c₀ = det N), found by Newton's method from above (Theobald's
    QCP), and the eigenvector is any column of adj(N − λI), which has rank one. When λ is
    (nearly) a double root, as for points on a line, that adjugate vanishes and Jacobi sweeps
    find an eigenvector instead; any of the best rotations is then returned.
    """
    sxx, sxy, sxz, syx, syy, syz, szx, szy, szz = covariance
    n = np.empty((4, 4))
    n[0, 0] = sxx + syy + szz
    n[1, 1] = sxx - syy - szz
    n[2, 2] = syy - sxx - szz
    n[3, 3] = szz - sxx - syy
    n[0, 1] = n[1, 0] = syz - szy
    n[0, 2] = n[2, 0] = szx - sxz
    n[0, 3] = n[3, 0] = sxy - syx
    n[1, 2] = n[2, 1] = sxy + syx
    n[1, 3] = n[3, 1] = szx + sxz
    n[2, 3] = n[3, 2] = syz + szy
    squares = 0.0
    for value in covariance:
        squares += value * value
    c2 = -2.0 * squares
    c1 = -8.0 * (sxx * (syy * szz - syz * szy) - sxy * (syx * szz - syz * szx) + sxz * (syx * szy - syy * szx))
    adjugate = np.empty((4, 4))
    c0 = _adjugate_and_determinant(n, adjugate)
    bound = 2.0 * np.sqrt(squares)  # the Frobenius norm of N, at or above its largest eigenvalue
    largest = bound
    for _ in range(_NEWTON_STEPS):
        square = largest * largest
        slope = 4.0 * square * largest + 2.0 * c2 * largest + c1
        if slope <= 0.0:
            break
        step = ((square + c2) * square + c1 * largest + c0) / slope
        largest -= step
        if abs(step) <= _NEWTON_TOLERANCE * bound:
            break
    for i in range(4):
        n[i, i] -= largest
    _adjugate_and_determinant(n, adjugate)
    column = 0
    for i in range(1, 4):
        if abs(adjugate[i, i]) > abs(adjugate[column, column]):
            column = i
    if abs(adjugate[column, column]) > _DEGENERATE * bound * bound * bound:
        quaternion = adjugate[:, column]
    else:
        for i in range(4):
            n[i, i] += largest
        quaternion = _leading_eigenvector(n)
    norm = np.sqrt(np.sum(quaternion * quaternion))
    return quaternion[0] / norm, quaternion[1] / norm, quaternion[2] / norm, quaternion[3] / norm


@kernel
def _adjugate_and_determinant(m: FloatArray, a: FloatArray) -> float:
    """det(M) of a 4×4 matrix, writing adj(M) into ``a``, from its 2×2 minors (Laplace expansion by pairs of rows)."""
    s0 = m[0, 0] * m[1, 1] - m[1, 0] * m[0, 1]
    s1 = m[0, 0] * m[1, 2] - m[1, 0] * m[0, 2]
    s2 = m[0, 0] * m[1, 3] - m[1, 0] * m[0, 3]
    s3 = m[0, 1] * m[1, 2] - m[1, 1] * m[0, 2]
    s4 = m[0, 1] * m[1, 3] - m[1, 1] * m[0, 3]
    s5 = m[0, 2] * m[1, 3] - m[1, 2] * m[0, 3]
    c5 = m[2, 2] * m[3, 3] - m[3, 2] * m[2, 3]
    c4 = m[2, 1] * m[3, 3] - m[3, 1] * m[2, 3]
    c3 = m[2, 1] * m[3, 2] - m[3, 1] * m[2, 2]
    c2 = m[2, 0] * m[3, 3] - m[3, 0] * m[2, 3]
    c1 = m[2, 0] * m[3, 2] - m[3, 0] * m[2, 2]
    c0 = m[2, 0] * m[3, 1] - m[3, 0] * m[2, 1]
    a[0, 0] = m[1, 1] * c5 - m[1, 2] * c4 + m[1, 3] * c3
    a[0, 1] = -m[0, 1] * c5 + m[0, 2] * c4 - m[0, 3] * c3
    a[0, 2] = m[3, 1] * s5 - m[3, 2] * s4 + m[3, 3] * s3
    a[0, 3] = -m[2, 1] * s5 + m[2, 2] * s4 - m[2, 3] * s3
    a[1, 0] = -m[1, 0] * c5 + m[1, 2] * c2 - m[1, 3] * c1
    a[1, 1] = m[0, 0] * c5 - m[0, 2] * c2 + m[0, 3] * c1
    a[1, 2] = -m[3, 0] * s5 + m[3, 2] * s2 - m[3, 3] * s1
    a[1, 3] = m[2, 0] * s5 - m[2, 2] * s2 + m[2, 3] * s1
    a[2, 0] = m[1, 0] * c4 - m[1, 1] * c2 + m[1, 3] * c0
    a[2, 1] = -m[0, 0] * c4 + m[0, 1] * c2 - m[0, 3] * c0
    a[2, 2] = m[3, 0] * s4 - m[3, 1] * s2 + m[3, 3] * s0
    a[2, 3] = -m[2, 0] * s4 + m[2, 1] * s2 - m[2, 3] * s0
    a[3, 0] = -m[1, 0] * c3 + m[1, 1] * c1 - m[1, 2] * c0
    a[3, 1] = m[0, 0] * c3 - m[0, 1] * c1 + m[0, 2] * c0
    a[3, 2] = -m[3, 0] * s3 + m[3, 1] * s1 - m[3, 2] * s0
    a[3, 3] = m[2, 0] * s3 - m[2, 1] * s1 + m[2, 2] * s0
    determinant: float = s0 * c5 - s1 * c4 + s2 * c3 + s3 * c2 - s4 * c1 + s5 * c0
    return determinant


@kernel
def _leading_eigenvector(symmetric: FloatArray) -> FloatArray:
    """The eigenvector (4,) of a symmetric 4×4 matrix for its largest eigenvalue, by cyclic Jacobi sweeps."""
    a = symmetric.copy()
    vectors = np.eye(4)
    scale = np.sum(a * a)
    for _ in range(_JACOBI_SWEEPS):
        off = 0.0
        for p in range(3):
            for q in range(p + 1, 4):
                off += a[p, q] * a[p, q]
        if off <= _JACOBI_TOLERANCE * scale:
            break
        for p in range(3):
            for q in range(p + 1, 4):
                apq = a[p, q]
                if apq == 0.0:
                    continue
                theta = (a[q, q] - a[p, p]) / (2.0 * apq)
                tangent = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    tangent = -tangent
                cosine = 1.0 / np.sqrt(tangent * tangent + 1.0)
                sine = tangent * cosine
                a[p, p] -= tangent * apq
                a[q, q] += tangent * apq
                a[p, q] = a[q, p] = 0.0
                for r in range(4):
                    if r not in (p, q):
                        arp, arq = a[r, p], a[r, q]
                        a[r, p] = a[p, r] = cosine * arp - sine * arq
                        a[r, q] = a[q, r] = cosine * arq + sine * arp
                    vrp, vrq = vectors[r, p], vectors[r, q]
                    vectors[r, p] = cosine * vrp - sine * vrq
                    vectors[r, q] = sine * vrp + cosine * vrq
    best = 0
    for i in range(1, 4):
        if a[i, i] > a[best, best]:
            best = i
    return vectors[:, best].copy()


@kernel
def rotation_of(covariance: FloatArray) -> FloatArray:
    """The rotation R (3, 3) that best maps centred source points a onto centred target points b
    (b ≈ R·a, maximising tr(R·H)), from their weighted cross-covariance H = Σ w·a·bᵀ (3, 3)."""
    rotation = np.empty((3, 3))
    h = covariance
    _write_rotation(
        _quaternion_of((h[0, 0], h[0, 1], h[0, 2], h[1, 0], h[1, 1], h[1, 2], h[2, 0], h[2, 1], h[2, 2])), rotation
    )
    return rotation


@kernel
def _write_rotation(quaternion: Quaternion, rotation: FloatArray) -> None:
    """Write into ``rotation`` (3, 3) the matrix of a unit quaternion (w, x, y, z), scalar first as in Horn's matrix."""
    w, x, y, z = quaternion
    rotation[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    rotation[0, 1] = 2.0 * (x * y - w * z)
    rotation[0, 2] = 2.0 * (x * z + w * y)
    rotation[1, 0] = 2.0 * (x * y + w * z)
    rotation[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    rotation[1, 2] = 2.0 * (y * z - w * x)
    rotation[2, 0] = 2.0 * (x * z - w * y)
    rotation[2, 1] = 2.0 * (y * z + w * x)
    rotation[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@kernel
def fit_into(
    source: FloatArray,
    points: FloatArray,
    columns: npt.NDArray[np.intp],
    weights: FloatArray,
    frame: tuple[FloatArray, FloatArray],
) -> None:
    """Write into ``frame`` (R (3, 3), t (3,)) the rigid motion with ``points[columns] ≈ source @ R.T + t``.

    ``source`` (K, 3), ``points`` (N, 3), ``columns`` (K,) and ``weights`` (K,): the weighted
    Kabsch fit, in scalars so that it allocates next to nothing.
    """
    rotation, translation = frame
    total = weights.sum()
    ax = ay = az = bx = by = bz = 0.0
    for k in range(columns.size):
        share = weights[k] / total
        ax += share * source[k, 0]
        ay += share * source[k, 1]
        az += share * source[k, 2]
        bx += share * points[columns[k], 0]
        by += share * points[columns[k], 1]
        bz += share * points[columns[k], 2]
    sxx = sxy = sxz = syx = syy = syz = szx = szy = szz = 0.0
    for k in range(columns.size):
        share = weights[k] / total
        x, y, z = share * (source[k, 0] - ax), share * (source[k, 1] - ay), share * (source[k, 2] - az)
        u, v, w = points[columns[k], 0] - bx, points[columns[k], 1] - by, points[columns[k], 2] - bz
        sxx += x * u
        sxy += x * v
        sxz += x * w
        syx += y * u
        syy += y * v
        syz += y * w
        szx += z * u
        szy += z * v
        szz += z * w
    _write_rotation(_quaternion_of((sxx, sxy, sxz, syx, syy, syz, szx, szy, szz)), rotation)
    for i in range(3):
        translation[i] = (bx, by, bz)[i] - rotation[i, 0] * ax - rotation[i, 1] * ay - rotation[i, 2] * az


@kernel
def rotate(rotation: FloatArray, vector: FloatArray) -> FloatArray:
    """R·v for one rotation (3, 3) and vector (3,), without a BLAS call's overhead."""
    result = np.empty(3)
    for i in range(3):
        result[i] = rotation[i, 0] * vector[0] + rotation[i, 1] * vector[1] + rotation[i, 2] * vector[2]
    return result


@kernel
def rotate_back(rotation: FloatArray, vector: FloatArray) -> FloatArray:
    """Rᵀ·v for one rotation (3, 3) and vector (3,): the vector in the rotated frame."""
    result = np.empty(3)
    for i in range(3):
        result[i] = rotation[0, i] * vector[0] + rotation[1, i] * vector[1] + rotation[2, i] * vector[2]
    return result


@kernel
def fit_points(
    source: FloatArray, points: FloatArray, columns: npt.NDArray[np.intp], weights: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """``fit_into`` returning R (3, 3) and t (3,)."""
    frame = (np.empty((3, 3)), np.empty(3))
    fit_into(source, points, columns, weights, frame)
    return frame


@kernel
def fit_frames(
    source: FloatArray, frames: FloatArray, columns: npt.NDArray[np.intp], weights: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """``fit_points`` of one source onto every frame of ``frames`` (T, N, 3): R (T, 3, 3), t (T, 3)."""
    count = frames.shape[0]
    rotations = np.empty((count, 3, 3))
    translations = np.empty((count, 3))
    for t in range(count):
        fit_into(source, frames[t], columns, weights, (rotations[t], translations[t]))
    return rotations, translations


def kabsch(source: FloatArray, target: FloatArray, weights: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
    """The rotation R and translation t that best map ``source`` points onto ``target`` points.

    ``source`` and ``target`` are (K, 3) with K >= 3 non-collinear points; ``weights`` (K,).
    Returns R (3, 3) and t (3,) with ``target ≈ source @ R.T + t``.
    """
    count = len(source)
    rotations, translations = fit_frames(  # one compiled entry point for one frame and many
        np.ascontiguousarray(source, dtype=np.float64),
        np.ascontiguousarray(target, dtype=np.float64)[None],
        np.arange(count),
        np.ones(count) if weights is None else np.ascontiguousarray(weights, dtype=np.float64),
    )
    return rotations[0], translations[0]


def warm_up() -> None:
    """Compile the fits now (from the on-disk cache when there is one) rather than on first use."""
    points = np.eye(3)
    fit_frames(points, points[None], np.arange(3), np.ones(3))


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

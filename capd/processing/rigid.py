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
Covariance = tuple[float, float, float, float, float, float, float, float, float]  # 3×3, row by row
Matrix4 = tuple[
    float, float, float, float, float, float, float, float, float, float, float, float, float, float, float, float
]  # 4×4, row by row

_NEWTON_STEPS = 50  # from the Frobenius bound Newton needs 5-10; the cap only bounds bad input
_NEWTON_TOLERANCE = 1e-14  # relative step at which the largest eigenvalue counts as found
_DEGENERATE = 1e-9  # adjugate scale (product of eigenvalue gaps, relative) under which λ is a double root
_POWER_STEPS = 64  # of the power iteration at a double root: each shrinks the other eigenvectors' share 3×


@kernel
def _quaternion_of(covariance: Covariance, bound: float) -> Quaternion:
    """The unit quaternion (w, x, y, z) that best maps centred source points a onto centred
    target points b, from their weighted cross-covariance H = Σ w·a·bᵀ (row by row): Horn's method.

    The quaternion is the eigenvector of Horn's symmetric, traceless 4×4 matrix N for its
    largest eigenvalue λ: λ is the largest root of det(N − λI) = λ⁴ + c₂λ² + c₁λ + c₀
    (c₂ = −2·ΣH², c₁ = −8·det H, c₀ = det N), found by Newton's method from above (Theobald's
    QCP), and the eigenvector is any column of adj(N − λI), which has rank one. When λ is
    (nearly) a double root, as for points on a line, that adjugate vanishes, as does the slope
    (where Newton stops: rounding alone would set its steps), and the power iteration on
    N + ‖N‖·I (positive semidefinite, λ + ‖N‖ its largest eigenvalue) finds a vector of λ's
    plane instead: one of the best rotations. Matrices are tuples (row by row) so that nothing
    is allocated. ``bound`` is an upper bound of λ (Newton starts from the least of it and N's
    Frobenius norm): the closer, the fewer steps.
    """
    sxx, sxy, sxz, syx, syy, syz, szx, szy, szz = covariance
    squares = 0.0
    for value in covariance:
        squares += value * value
    c2 = -2.0 * squares
    c1 = -8.0 * (sxx * (syy * szz - syz * szy) - sxy * (syx * szz - syz * szx) + sxz * (syx * szy - syy * szx))
    c0 = _adjugate_and_determinant(_horn_matrix(covariance, 0.0))[1]
    frobenius = 2.0 * np.sqrt(squares)  # N's, at or above its largest eigenvalue
    if frobenius == 0.0:  # no spread at all: any rotation fits, the identity is simplest
        return 1.0, 0.0, 0.0, 0.0
    largest = min(bound, frobenius)
    flat = _DEGENERATE * frobenius * frobenius * frobenius  # the slope (and adjugate) of a double root
    for _ in range(_NEWTON_STEPS):
        square = largest * largest
        slope = 4.0 * square * largest + 2.0 * c2 * largest + c1
        if slope <= flat:  # at a (nearly) double root, where rounding alone would set the step
            break
        step = ((square + c2) * square + c1 * largest + c0) / slope
        largest -= step
        if abs(step) <= _NEWTON_TOLERANCE * frobenius:
            break
    adjugate = _adjugate_and_determinant(_horn_matrix(covariance, largest))[0]
    column = 0
    for i in range(1, 4):
        if abs(adjugate[5 * i]) > abs(adjugate[5 * column]):
            column = i
    if abs(adjugate[5 * column]) > flat:
        w, x, y, z = adjugate[column], adjugate[4 + column], adjugate[8 + column], adjugate[12 + column]
    else:
        w, x, y, z = _leading_vector(_horn_matrix(covariance, -frobenius))
    norm = np.sqrt(w * w + x * x + y * y + z * z)
    return w / norm, x / norm, y / norm, z / norm


@kernel
def _horn_matrix(covariance: Covariance, shift: float) -> Matrix4:
    """Horn's symmetric 4×4 matrix N of a cross-covariance, minus ``shift`` times the identity."""
    sxx, sxy, sxz, syx, syy, syz, szx, szy, szz = covariance
    n01, n02, n03 = syz - szy, szx - sxz, sxy - syx
    n12, n13, n23 = sxy + syx, szx + sxz, syz + szy
    # fmt: off
    return (
        sxx + syy + szz - shift, n01, n02, n03,
        n01, sxx - syy - szz - shift, n12, n13,
        n02, n12, syy - sxx - szz - shift, n23,
        n03, n13, n23, szz - sxx - syy - shift,
    )
    # fmt: on


@kernel
def _leading_vector(positive: Matrix4) -> Quaternion:
    """A vector of the leading eigenvectors' span of a positive semidefinite 4×4 matrix, by power
    iteration from its longest column (which has a share of that span)."""
    best, longest = 0, -1.0
    for j in range(4):
        length = positive[j] ** 2 + positive[4 + j] ** 2 + positive[8 + j] ** 2 + positive[12 + j] ** 2
        if length > longest:
            best, longest = j, length
    w, x, y, z = positive[best], positive[4 + best], positive[8 + best], positive[12 + best]
    for _ in range(_POWER_STEPS):
        norm = np.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w / norm, x / norm, y / norm, z / norm
        w, x, y, z = (
            positive[0] * w + positive[1] * x + positive[2] * y + positive[3] * z,
            positive[4] * w + positive[5] * x + positive[6] * y + positive[7] * z,
            positive[8] * w + positive[9] * x + positive[10] * y + positive[11] * z,
            positive[12] * w + positive[13] * x + positive[14] * y + positive[15] * z,
        )
    return w, x, y, z


@kernel
def _adjugate_and_determinant(m: Matrix4) -> tuple[Matrix4, float]:
    """adj(M) and det(M) of a 4×4 matrix, from its 2×2 minors (Laplace expansion by pairs of rows)."""
    m00, m01, m02, m03, m10, m11, m12, m13, m20, m21, m22, m23, m30, m31, m32, m33 = m
    s0 = m00 * m11 - m10 * m01
    s1 = m00 * m12 - m10 * m02
    s2 = m00 * m13 - m10 * m03
    s3 = m01 * m12 - m11 * m02
    s4 = m01 * m13 - m11 * m03
    s5 = m02 * m13 - m12 * m03
    c5 = m22 * m33 - m32 * m23
    c4 = m21 * m33 - m31 * m23
    c3 = m21 * m32 - m31 * m22
    c2 = m20 * m33 - m30 * m23
    c1 = m20 * m32 - m30 * m22
    c0 = m20 * m31 - m30 * m21
    # fmt: off
    adjugate = (
        m11 * c5 - m12 * c4 + m13 * c3, -m01 * c5 + m02 * c4 - m03 * c3,
        m31 * s5 - m32 * s4 + m33 * s3, -m21 * s5 + m22 * s4 - m23 * s3,
        -m10 * c5 + m12 * c2 - m13 * c1, m00 * c5 - m02 * c2 + m03 * c1,
        -m30 * s5 + m32 * s2 - m33 * s1, m20 * s5 - m22 * s2 + m23 * s1,
        m10 * c4 - m11 * c2 + m13 * c0, -m00 * c4 + m01 * c2 - m03 * c0,
        m30 * s4 - m31 * s2 + m33 * s0, -m20 * s4 + m21 * s2 - m23 * s0,
        -m10 * c3 + m11 * c1 - m12 * c0, m00 * c3 - m01 * c1 + m02 * c0,
        -m30 * s3 + m31 * s1 - m32 * s0, m20 * s3 - m21 * s1 + m22 * s0,
    )
    # fmt: on
    determinant: float = s0 * c5 - s1 * c4 + s2 * c3 + s3 * c2 - s4 * c1 + s5 * c0
    return adjugate, determinant


@kernel
def rotation_of(covariance: FloatArray) -> FloatArray:
    """The rotation R (3, 3) that best maps centred source points a onto centred target points b
    (b ≈ R·a, maximising tr(R·H)), from their weighted cross-covariance H = Σ w·a·bᵀ (3, 3)."""
    rotation = np.empty((3, 3))
    h = covariance
    _write_rotation(
        _quaternion_of((h[0, 0], h[0, 1], h[0, 2], h[1, 0], h[1, 1], h[1, 2], h[2, 0], h[2, 1], h[2, 2]), np.inf),
        rotation,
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
    spread = 0.0  # Σ share·(|a|² + |b|²)/2 bounds Σ share·b·R·a, Horn's eigenvalue, from above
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
        spread += 0.5 * (x * (source[k, 0] - ax) + y * (source[k, 1] - ay) + z * (source[k, 2] - az))
        spread += 0.5 * share * (u * u + v * v + w * w)
    _write_rotation(_quaternion_of((sxx, sxy, sxz, syx, syy, syz, szx, szy, szz), spread), rotation)
    for i in range(3):
        translation[i] = (bx, by, bz)[i] - rotation[i, 0] * ax - rotation[i, 1] * ay - rotation[i, 2] * az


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

    ``source`` and ``target`` are (K, 3) with K >= 3 points; ``weights`` (K,). Returns R (3, 3)
    and t (3,) with ``target ≈ source @ R.T + t`` (for points on a line, any of the best R).
    """
    count = len(source)
    rotations, translations = fit_frames(  # one compiled entry point for one frame and many
        np.ascontiguousarray(source, dtype=np.float64),
        np.ascontiguousarray(target, dtype=np.float64)[None],
        np.arange(count),
        np.ones(count) if weights is None else np.ascontiguousarray(weights, dtype=np.float64),
    )
    return rotations[0], translations[0]


def apply(rotation: FloatArray, translation: FloatArray, points: FloatArray) -> FloatArray:
    """Map ``points`` (..., 3) by R (..., 3, 3) and t (..., 3)."""
    mapped: FloatArray = np.einsum("...ij,...j->...i", rotation, points) + translation
    return mapped

"""Which points of a take are physical markers a camera can see, and which a model computed; pure numpy.

A processed take often holds, beside its markers, points a model computed from them: segment
frames drawn as points, joint centres, centres of mass, solved rigid bodies' ideal markers. Not
every vendor lists them as model outputs (``POINT:ANGLES`` and the like name only angles,
forces, moments and powers), nor marks them in the fourth word of their samples (Vicon Nexus
writes a zero residual and no camera on every point of its Plug-in Gait trials, markers too), so
a point is taken for computed when any of these holds (no marker of any shared take meets one:
docs/design.md):

- **not measured**: in a take that records residuals (some sample has one above zero), every
  sample of the point carries a zero residual, the C3D specification's mark of a point no camera
  reconstructed (``unmeasured_points``);
- **a segment frame**: the point is the origin of three others at one distance from it along
  three mutually perpendicular lines, in every frame they share, as Plug-in Gait draws each
  segment's axes (``PELO`` with ``PELA``, ``PELL``, ``PELP``); the four are computed
  (``frame_points``);
- **a known virtual marker** by name, as BTK's known-virtual-markers filter lists them beside the
  frames: ``CentreOfMass``, ``CentreOfMassFloor`` (``VIRTUAL_MARKERS``);
- **rigid with another point**: a computed point moves rigidly with the points it was computed
  from, at a distance that never changes, while two physical markers never keep a distance to a
  hundredth of a millimetre (skin moves, and every measurement has noise). Points linked so,
  directly or through others, are at most one physical marker: the first of them in the take's
  order is kept (vendors write the labelled markers first, then what their models make), the
  others are computed (``computed_points``). A take with no noise at all (synthetic, every
  marker of a body exactly rigid) is not a studio's recording and would lose all but one marker
  of each rigid body.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from capd.frame import BoolArray, FloatArray

if TYPE_CHECKING:
    from capd.formats.c3d import MarkerData

RIGID_TOLERANCE_M = 5e-5  # standard deviation of a distance that never changes (0.05 mm)
MIN_COMMON_FRAMES = 10  # frames two points must share to be compared
MAX_FRAMES = 300  # frames compared, spread over the take (a long take needs no more; each camera asks)
# A segment frame's legs are equal and at right angles to this share (0.5 %, 0.3 degrees): a
# model writes them exact, and a take stored as integers keeps them to its scale (0.1 mm on 60 mm).
FRAME_TOLERANCE = 5e-3
MIN_LEG_M = 0.005  # shorter legs are no frame (and their directions are noise)
SCREENING_FRAMES = 3  # frames of an origin its possible legs are found on, before all of them
VIRTUAL_MARKERS = frozenset({"CentreOfMass", "CentreOfMassFloor"})


def _sampled(positions: FloatArray, valid: BoolArray) -> tuple[FloatArray, BoolArray]:
    rows = slice(None, None, max(1, len(valid) // MAX_FRAMES))
    return positions[rows], valid[rows]


def computed_points(positions: FloatArray, valid: BoolArray) -> list[int]:
    """The columns of ``positions`` (F, N, 3) with ``valid`` (F, N) that a model computed: of each
    set of points whose distances never change, all but the first."""
    count = valid.shape[1]
    points, seen = _sampled(positions, valid)
    parent = list(range(count))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(count - 1):
        both = seen[:, i, None] & seen[:, i + 1 :]
        distance = np.linalg.norm(points[:, i + 1 :] - points[:, i, None], axis=2)
        shared = both.sum(axis=0)
        mean = np.where(both, distance, 0.0).sum(axis=0) / np.maximum(shared, 1)
        spread = np.sqrt(np.where(both, (distance - mean) ** 2, 0.0).sum(axis=0) / np.maximum(shared, 1))
        for j in np.flatnonzero((shared >= MIN_COMMON_FRAMES) & (spread <= RIGID_TOLERANCE_M)):
            a, b = root(i), root(i + 1 + int(j))
            parent[max(a, b)] = min(a, b)  # the root of a set is its first point
    return [i for i in range(count) if root(i) != i]


def _frame_legs(points: FloatArray, seen: BoolArray, origin: int, min_frames: int) -> BoolArray:
    """(N, N): which pairs of points are, in every frame they share with ``origin`` (at least
    ``min_frames``), at one distance from it along perpendicular lines."""
    legs = points - points[:, origin, None]
    length = np.linalg.norm(legs, axis=2)
    there = seen & seen[:, origin, None] & (length > MIN_LEG_M)
    unit = legs / np.where(there, length, 1.0)[:, :, None]
    both = there[:, :, None] & there[:, None, :]
    cosine = np.abs(np.einsum("fai,fbi->fab", unit, unit))
    longer = np.maximum(length[:, :, None], length[:, None, :])
    equal = np.abs(length[:, :, None] - length[:, None, :]) <= FRAME_TOLERANCE * longer
    holds = np.all(~both | ((cosine <= FRAME_TOLERANCE) & equal), axis=0)
    return holds & (both.sum(axis=0) >= min_frames)  # type: ignore[no-any-return]


def frame_points(positions: FloatArray, valid: BoolArray) -> set[int]:
    """The columns of ``positions`` (F, N, 3) with ``valid`` (F, N) that draw segment frames: an
    origin and three points at one distance from it along mutually perpendicular lines, in every
    frame the four share (the points that could be legs of an origin are found on a few of its
    frames, then tried on all those compared)."""
    points, seen = _sampled(positions, valid)
    found: set[int] = set()
    for origin in range(valid.shape[1]):
        frames = np.flatnonzero(seen[:, origin])
        if len(frames) < MIN_COMMON_FRAMES:
            continue
        screen = frames[np.linspace(0, len(frames) - 1, SCREENING_FRAMES).astype(np.int64)]
        candidates = np.flatnonzero(_frame_legs(points[screen], seen[screen], origin, 1).any(axis=1))
        if len(candidates) < 3:
            continue
        columns = [origin, *candidates.tolist()]
        pairs = _frame_legs(points[:, columns], seen[:, columns], 0, MIN_COMMON_FRAMES)[1:, 1:]
        for a in range(len(candidates)):
            for b in (np.flatnonzero(pairs[a, a + 1 :]) + a + 1).tolist():
                for c in (np.flatnonzero(pairs[a, b + 1 :] & pairs[b, b + 1 :]) + b + 1).tolist():
                    found.update((origin, int(candidates[a]), int(candidates[b]), int(candidates[c])))
    return found


def unmeasured_points(residual: FloatArray, valid: BoolArray) -> set[int]:
    """The columns whose every valid sample has a zero residual (F, N), in a take that records
    residuals at all: by the C3D specification, points no camera reconstructed. A take with no
    residual above zero anywhere (many write none) says nothing so."""
    if not (residual[valid] > 0).any():
        return set()
    return {int(i) for i in np.flatnonzero(valid.any(axis=0) & ~np.any(valid & (residual > 0), axis=0))}


def physical_markers(data: MarkerData) -> list[int]:
    """The columns of a take's physical markers: its points but the model outputs it lists
    (angles, forces...) and the points computed from markers (see the module's docstring)."""
    from capd.formats.c3d import model_outputs  # noqa: PLC0415 - the C3D layer only when a take is used

    outputs = model_outputs(data)
    points = [i for i in range(data.marker_count) if i not in outputs]
    points = [i for i in points if data.labels[i].rsplit(":", 1)[-1] not in VIRTUAL_MARKERS]
    unmeasured = unmeasured_points(data.residual[:, points], data.valid[:, points])
    points = [p for k, p in enumerate(points) if k not in unmeasured]
    frames = frame_points(data.positions[:, points], data.valid[:, points])
    points = [p for k, p in enumerate(points) if k not in frames]
    computed = {points[c] for c in computed_points(data.positions[:, points], data.valid[:, points])}
    return [i for i in points if i not in computed]

"""A virtual capture volume: true marker paths seen by simulated cameras as blobs; no device bytes.

Markers come from a real take (a C3D file) or any (T, N, 3) array in metres. Each simulated
camera is a calibrated ``Camera`` placed around the volume; ``Volume.observe`` gives, for one
instant and one camera, the blobs that camera would report: the markers' projections through the
lens, minus those hidden behind the body (capsules around the links), off the sensor (lost at
the edge) or dropped at random, with pixel noise, and with markers that project closer than a
blob's size merged into one blob (centroid weighted by size). The truth stays available:
``Volume.truth(frame)`` and, per blob, which markers it came from.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from capd.frame import FloatArray
from capd.optical.camera import Camera, Intrinsics


def ring_of_cameras(
    count: int,
    intrinsics: Intrinsics,
    *,
    centre: Sequence[float],
    radius_m: float,
    height_m: float,
    prefix: str = "cam",
    aim_height_m: float | None = None,
) -> list[Camera]:
    """``count`` cameras evenly around a circle about ``centre`` (world), all aimed at it, high
    up like a studio's; names ``prefix1``, ``prefix2``..."""
    cx, cy, cz = (float(v) for v in centre)
    target = np.array([cx, cy, cz if aim_height_m is None else aim_height_m])
    cameras = []
    for i in range(count):
        angle = 2.0 * math.pi * i / count + 0.3
        position = np.array([cx + radius_m * math.cos(angle), cy + radius_m * math.sin(angle), height_m])
        cameras.append(Camera.looking_at(f"{prefix}{i + 1}", intrinsics, position, target))
    return cameras


@dataclass(frozen=True)
class Capsule:
    """A body part that hides markers: a segment between two points with a radius (metres)."""

    start: FloatArray
    end: FloatArray
    radius: float


@dataclass(frozen=True)
class Blobs:
    """One camera's view of one instant: pixels (K, 2), sizes (K,) in pixels, and for each blob
    the indices of the markers it shows (more than one when they merged)."""

    pixels: FloatArray
    sizes: FloatArray
    sources: list[list[int]] = field(default_factory=list)

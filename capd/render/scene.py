"""What a picture of a take shows (markers, a skeleton's bones, the floor) and the camera; no drawing.

``scene_of`` turns any take into a ``Scene``: a take with joints (BVH, ASF/AMC, a solved take)
shows its joints and bones; a take of markers or sensors shows its channels as points, and with
an SDF also the skeleton its source gives (joint centres joined by the SDF's links). One
``Camera`` (a pinhole at an azimuth, elevation and distance around a target, capd's Z up)
projects for every output, POV-Ray's included, so a test can find the figure's pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from capd.errors import UsageError
from capd.frame import BoolArray, FloatArray
from capd.skeleton import Skeleton
from capd.solve.retarget import take_points
from capd.stages.angles import JointModel, source_for
from capd.takes.model import TakeData, TimeMarker

Show = Literal["markers", "skeleton", "both"]


@dataclass(frozen=True)
class Scene:
    """Markers (T, M, 3) and joints (T, J, 3) with validity, bones as joint index pairs."""

    rate_hz: float
    markers: FloatArray
    markers_valid: BoolArray
    markers_filled: BoolArray
    joints: FloatArray
    joints_valid: BoolArray
    bones: list[tuple[int, int]]
    time_markers: list[TimeMarker] = field(default_factory=list)

    @property
    def frame_count(self) -> int:
        return int(max(self.markers.shape[0], self.joints.shape[0]))

    def all_points(self) -> FloatArray:
        """Every valid point of every frame (N, 3), for framing the camera."""
        points = [self.markers[self.markers_valid], self.joints[self.joints_valid]]
        return np.concatenate([p.reshape(-1, 3) for p in points], axis=0)


def scene_of(data: TakeData, skeleton: Skeleton | None = None, show: Show = "both", source: str | None = None) -> Scene:
    """What to draw of ``data``; ``skeleton`` (an SDF) gives markers or sensors their bones."""
    frames = data.frames
    count = len(frames)
    rate = data.header.rate_hz or 1.0
    empty: FloatArray = np.zeros((count, 0, 3))
    no_points: BoolArray = np.zeros((count, 0), dtype=bool)
    bones: list[tuple[int, int]] = []
    if data.header.skeleton is not None and frames.joints is not None:
        points = take_points(data)
        bones = [(parent, child) for child, parent in enumerate(points.parents) if parent >= 0]
        every = np.ones(points.positions.shape[:2], dtype=bool)
        return Scene(rate, empty, no_points, no_points, points.positions, every, bones, list(data.header.markers))
    markers: FloatArray = frames.positions
    valid: BoolArray = frames.valid
    filled: BoolArray = frames.filled
    joints: FloatArray = empty
    joints_valid: BoolArray = no_points
    if skeleton is not None and show != "markers":
        model = JointModel(skeleton, source_for(skeleton, source), data.header.layout.names)
        rotations = frames.rotations if data.header.has_rotations else None
        joints, joints_valid, _, _ = model.pose(frames.positions, frames.valid, rotations)
        bones = [(int(a), int(b)) for a, b in model.link_ends if model.observable[a] and model.observable[b]]
    elif show == "skeleton":
        raise UsageError("showing a skeleton of markers or sensors needs --sdf (the skeleton they follow)")
    if show == "skeleton":
        markers, valid, filled = empty, no_points, no_points
    return Scene(rate, markers, valid, filled, joints, joints_valid, bones, list(data.header.markers))


@dataclass(frozen=True)
class Camera:
    """A pinhole camera looking at ``target`` from ``azimuth_deg`` (about Z, from +X towards +Y),
    ``elevation_deg`` above the floor and ``distance_m`` away; ``fov_deg`` is horizontal."""

    target: tuple[float, float, float]
    azimuth_deg: float = 30.0
    elevation_deg: float = 15.0
    distance_m: float = 5.0
    fov_deg: float = 50.0
    width: int = 640
    height: int = 480

    @classmethod
    def framing(cls, points: FloatArray, azimuth_deg: float, elevation_deg: float, size: tuple[int, int]) -> Camera:
        """A camera at the given angles far enough back to see every point."""
        width, height = size
        fov_deg = cls.fov_deg
        if len(points) == 0:
            return cls((0.0, 0.0, 1.0), azimuth_deg, elevation_deg, 5.0, fov_deg, width, height)
        low, high = np.min(points, axis=0), np.max(points, axis=0)
        centre = (low + high) / 2.0
        radius = max(float(np.linalg.norm(high - low)) / 2.0, 0.5)
        narrow = math.radians(fov_deg) / 2.0 * min(1.0, height / width)
        distance = radius / math.sin(narrow) * 1.05
        target = (float(centre[0]), float(centre[1]), float(centre[2]))
        return cls(target, azimuth_deg, elevation_deg, distance, fov_deg, width, height)

    @property
    def position(self) -> FloatArray:
        azimuth, elevation = math.radians(self.azimuth_deg), math.radians(self.elevation_deg)
        offset = np.array(
            [math.cos(elevation) * math.cos(azimuth), math.cos(elevation) * math.sin(azimuth), math.sin(elevation)]
        )
        result: FloatArray = np.asarray(self.target) + self.distance_m * offset
        return result

    def basis(self) -> FloatArray:
        """Rows: the camera's right, up and forward unit vectors in capd's axes."""
        forward = np.asarray(self.target) - self.position
        forward /= np.linalg.norm(forward)
        right: FloatArray = np.cross(forward, [0.0, 0.0, 1.0])
        if np.linalg.norm(right) < 1e-9:  # looking straight down or up
            right = np.array([0.0, -1.0, 0.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        return np.stack([right, up, forward])

    @property
    def focal_px(self) -> float:
        return self.width / 2.0 / math.tan(math.radians(self.fov_deg) / 2.0)

    def project(self, points: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Pixel coordinates (..., 2) (x right, y down, from the top-left corner) and depth (...)."""
        camera = (np.asarray(points) - self.position) @ self.basis().T
        depth = camera[..., 2]
        safe = np.where(depth > 1e-6, depth, np.nan)
        x = self.width / 2.0 + self.focal_px * camera[..., 0] / safe
        y = self.height / 2.0 - self.focal_px * camera[..., 1] / safe
        return np.stack([x, y], axis=-1), depth


def floor_grid(camera: Camera, spacing_m: float = 0.5, lines: int = 12) -> list[tuple[FloatArray, FloatArray]]:
    """Grid lines on the floor (Z = 0) around the camera's target, as (start, end) points."""
    centre_x = round(camera.target[0] / spacing_m) * spacing_m
    centre_y = round(camera.target[1] / spacing_m) * spacing_m
    half = lines // 2 * spacing_m
    segments = []
    for k in range(-(lines // 2), lines // 2 + 1):
        offset = k * spacing_m
        segments.append(
            (np.array([centre_x + offset, centre_y - half, 0.0]), np.array([centre_x + offset, centre_y + half, 0.0]))
        )
        segments.append(
            (np.array([centre_x - half, centre_y + offset, 0.0]), np.array([centre_x + half, centre_y + offset, 0.0]))
        )
    return segments

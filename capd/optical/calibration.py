"""Camera calibration from an L-frame and a wand wave by bundle adjustment; math and file I/O only.

The L-frame (markers at known positions on the floor) fixes the world frame: every camera's
first pose comes from its view of the L-frame (a multi-start perspective-n-point fit). The wand
(two or three markers at known spacing along a line) is then waved through the volume; its
frames are matched across cameras with those first poses, and scipy's ``least_squares`` adjusts
all camera poses and every wand position together so that the reprojection error of the wand
and the L-frame is smallest. Intrinsics (focal lengths, principal point, distortion) are taken as
given and held fixed.

Calibration files are TOML: one ``[[camera]]`` table per camera with its intrinsics and pose.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix
from scipy.spatial.transform import Rotation

from capd.errors import FormatError
from capd.files import read_text, write_text_atomically
from capd.frame import FloatArray
from capd.optical.camera import Camera, CameraRig, Intrinsics, as_triple
from capd.optical.epipolar import NO_BLOB, match

BlobFrames = Sequence[FloatArray]
"""One camera's recording: for each frame, its blobs as (K, 2) pixels (or (K, 3) with sizes)."""


@dataclass(frozen=True)
class LFrame:
    """The floor square: marker positions (metres, world frame). The first three lie on the long
    arm (origin, a nearer and a farther marker); the fourth ends the short arm."""

    points: FloatArray = field(
        default_factory=lambda: np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.3, 0.0]])
    )


@dataclass(frozen=True)
class Wand:
    """Two or three markers along a line, at ``offsets`` (metres) from the first one. With three,
    the spacings must differ so the ends can be told apart."""

    offsets: tuple[float, ...] = (0.0, 0.15, 0.40)

    def __post_init__(self) -> None:
        if len(self.offsets) not in (2, 3):
            raise ValueError("a wand has two or three markers")


@dataclass(frozen=True)
class CalibrationResult:
    """Calibrated cameras and how well they fit: RMS reprojection error per camera (pixels)."""

    cameras: list[Camera]
    rms_px: dict[str, float]
    wand_frames: int


def calibrate(
    cameras: Sequence[Camera],
    lframe_blobs: Mapping[str, BlobFrames],
    wand_blobs: Mapping[str, BlobFrames],
    lframe: LFrame | None = None,
    wand: Wand | None = None,
) -> CalibrationResult:
    """Solve every camera's pose. ``cameras`` give names and intrinsics (their poses are ignored);
    the blob recordings are keyed by camera name, frame by frame (every camera the same count)."""
    lframe = lframe or LFrame()
    wand = wand or Wand()
    problems = [c.name for c in cameras if c.name not in lframe_blobs or c.name not in wand_blobs]
    if problems:
        raise ValueError(f"no L-frame or wand recording for camera(s) {', '.join(problems)}")
    averaged = [_lframe_pixels(c, lframe_blobs[c.name]) for c in cameras]
    lframe_pixels = [pixels for pixels, _ in averaged]
    lframe_frames = min(frames for _, frames in averaged)
    first = [
        solve_pnp(c.intrinsics, lframe.points, pixels, c.name) for c, pixels in zip(cameras, lframe_pixels, strict=True)
    ]
    frames = _wand_observations(CameraRig(first), [wand_blobs[c.name] for c in cameras], wand)
    if len(frames) < 10:
        raise ValueError(f"only {len(frames)} wand frames were seen by two or more cameras (need 10)")
    return _bundle_adjust(
        first=first,
        lframe_points=lframe.points,
        lframe_pixels=lframe_pixels,
        lframe_weight=math.sqrt(lframe_frames),
        frames=frames,
        wand=wand,
    )


def solve_pnp(intrinsics: Intrinsics, points: FloatArray, pixels: FloatArray, name: str = "camera") -> Camera:
    """The pose of a camera seeing world ``points`` (N >= 4) at ``pixels``.

    The L-frame's three collinear markers make the plane-to-image homography degenerate, so the
    pose is fitted by Levenberg-Marquardt from cameras placed all around the points, looking at
    them, and the best fit wins.
    """
    centre = points.mean(axis=0)

    which = np.zeros(len(points), dtype=np.int64)

    def residual(params: FloatArray) -> FloatArray:
        rotation = Rotation.from_rotvec(params[:3]).as_matrix()[None]
        projected = _project(rotation, params[None, 3:], [intrinsics], which, points)
        return (projected - pixels).ravel()

    good_enough = 0.5 * len(points)  # cost of half a pixel RMS: the basin of the true pose
    best: tuple[float, FloatArray] | None = None
    for azimuth in np.radians(np.arange(0.0, 360.0, 30.0)):
        for elevation in np.radians([15.0, 45.0]):
            for distance in (2.5, 6.0):
                direction = np.array(
                    [
                        math.cos(azimuth) * math.cos(elevation),
                        math.sin(azimuth) * math.cos(elevation),
                        math.sin(elevation),
                    ]
                )
                guess = Camera.looking_at(name, intrinsics, centre + distance * direction, centre)
                _, in_front = guess.project(points)
                if not in_front.all():
                    continue
                start = np.concatenate([np.asarray(guess.rotvec), np.asarray(guess.translation)])
                fit = least_squares(residual, start, method="lm")
                cost = float(fit.cost)
                if best is None or cost < best[0]:
                    best = (cost, fit.x)
        if best is not None and best[0] < good_enough:
            break
    if best is None:
        raise ValueError(f"no pose of camera {name} fits its view of the L-frame")
    return Camera(name, intrinsics, as_triple(best[1][:3]), as_triple(best[1][3:]))


def label_lframe(pixels: FloatArray) -> FloatArray | None:
    """The four L-frame blobs (4, 2) put in ``LFrame.points`` order, or None if they do not look
    like one: the most collinear three are the long arm, ordered from the end nearer its middle
    marker (the origin); the fourth is the short arm."""
    if len(pixels) != 4:
        return None
    best: tuple[float, tuple[int, ...]] | None = None
    for triple in itertools.combinations(range(4), 3):
        a, b, c = pixels[list(triple)]
        spread = max(np.linalg.norm(b - a), np.linalg.norm(c - a), np.linalg.norm(c - b))
        area = abs(float((b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0])) / max(float(spread) ** 2, 1e-9)
        if best is None or area < best[0]:
            best = (area, triple)
    assert best is not None
    if best[0] > 0.02:
        return None
    arm = pixels[list(best[1])]
    short = pixels[next(i for i in range(4) if i not in best[1])]
    direction = arm[np.argmax(np.linalg.norm(arm - arm[0], axis=1))] - arm[0]
    order = np.argsort(arm @ direction)
    ends = arm[order[[0, 2]]]
    middle = arm[order[1]]
    if np.linalg.norm(ends[0] - middle) > np.linalg.norm(ends[1] - middle):
        ends = ends[::-1]
    return np.stack([ends[0], middle, ends[1], short])


def _lframe_pixels(camera: Camera, frames: BlobFrames) -> tuple[FloatArray, int]:
    """The L-frame's blobs in one camera averaged over a still recording, and how many frames."""
    labelled = [label_lframe(np.asarray(f)[:, :2]) for f in frames]
    found = [f for f in labelled if f is not None]
    if not found:
        raise ValueError(f"camera {camera.name} never saw the four L-frame markers")
    return np.mean(found, axis=0), len(found)


@dataclass(frozen=True)
class _WandFrame:
    points: FloatArray  # (M, 3) first guess of the wand markers, in wand order
    views: np.ndarray  # (M, C) blob index per marker and camera, NO_BLOB where unseen
    pixels: list[FloatArray]  # per camera, that frame's blobs (K, 2)


def _wand_observations(rig: CameraRig, recordings: list[BlobFrames], wand: Wand) -> list[_WandFrame]:
    frame_count = min(len(r) for r in recordings)
    offsets = np.asarray(wand.offsets)
    expected = np.abs(offsets[:, None] - offsets[None])
    frames: list[_WandFrame] = []
    for index in range(frame_count):
        pixels = [
            np.asarray(r[index], dtype=float).reshape(-1, np.shape(r[index])[-1] if len(r[index]) else 2)[:, :2]
            for r in recordings
        ]
        directions = [
            rig.directions(c, rig.cameras[c].intrinsics.undistort(p)) if len(p) else np.zeros((0, 3))
            for c, p in enumerate(pixels)
        ]
        found = match(rig, directions, tolerance_px=10.0, min_views=2)
        chosen = _pick_wand(found.positions, expected)
        if chosen is None:
            continue
        frames.append(_WandFrame(found.positions[chosen], found.views[chosen], pixels))
    return frames


def _pick_wand(points: FloatArray, expected: FloatArray) -> list[int] | None:
    count = len(expected)
    best: tuple[float, list[int]] | None = None
    for ordered in itertools.permutations(range(len(points)), count):
        chosen = list(ordered)
        if count == 2 and chosen[0] > chosen[1]:
            continue
        distances = np.linalg.norm(points[chosen][:, None] - points[chosen][None], axis=2)
        error = float(np.max(np.abs(distances - expected)))
        if error < 0.03 and (best is None or error < best[0]):
            best = (error, chosen)
    return None if best is None else best[1]


def _bundle_adjust(
    *,
    first: list[Camera],
    lframe_points: FloatArray,
    lframe_pixels: list[FloatArray],
    lframe_weight: float,
    frames: list[_WandFrame],
    wand: Wand,
) -> CalibrationResult:
    cameras = len(first)
    offsets = np.asarray(wand.offsets)
    obs_camera: list[int] = []
    obs_frame: list[int] = []
    obs_marker: list[int] = []
    obs_pixel: list[FloatArray] = []
    for f, frame in enumerate(frames):
        for marker in range(len(offsets)):
            for c in range(cameras):
                blob = frame.views[marker, c]
                if blob != NO_BLOB:
                    obs_camera.append(c)
                    obs_frame.append(f)
                    obs_marker.append(marker)
                    obs_pixel.append(frame.pixels[c][blob])
    wand_camera = np.asarray(obs_camera)
    wand_frame = np.asarray(obs_frame)
    wand_offset = offsets[np.asarray(obs_marker)]
    wand_pixel = np.asarray(obs_pixel)
    lf_camera = np.repeat(np.arange(cameras), len(lframe_points))
    lf_points = np.tile(lframe_points, (cameras, 1))
    lf_pixel = np.concatenate(lframe_pixels)

    start_wand = np.zeros((len(frames), 5))
    for f, frame in enumerate(frames):
        direction = frame.points[-1] - frame.points[0]
        direction /= np.linalg.norm(direction)
        start_wand[f, :3] = frame.points[0]
        start_wand[f, 3] = math.acos(float(np.clip(direction[2], -1.0, 1.0)))
        start_wand[f, 4] = math.atan2(direction[1], direction[0])
    start_cameras = np.concatenate([np.r_[np.asarray(c.rotvec), np.asarray(c.translation)] for c in first])
    start = np.concatenate([start_cameras, start_wand.ravel()])
    intrinsics = [c.intrinsics for c in first]

    def residuals(params: FloatArray) -> FloatArray:
        poses = params[: 6 * cameras].reshape(cameras, 6)
        wands = params[6 * cameras :].reshape(-1, 5)
        rotations = Rotation.from_rotvec(poses[:, :3]).as_matrix()
        theta = wands[wand_frame, 3]
        phi = wands[wand_frame, 4]
        direction = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)
        world = wands[wand_frame, :3] + wand_offset[:, None] * direction
        wand_error = _project(rotations, poses[:, 3:], intrinsics, wand_camera, world) - wand_pixel
        lf_error = _project(rotations, poses[:, 3:], intrinsics, lf_camera, lf_points) - lf_pixel
        return np.concatenate([wand_error.ravel(), lframe_weight * lf_error.ravel()])

    sparsity = lil_matrix((2 * (len(wand_pixel) + len(lf_pixel)), len(start)), dtype=int)
    rows = np.arange(len(wand_pixel))
    for axis in range(2):
        for k in range(6):
            sparsity[2 * rows + axis, 6 * wand_camera + k] = 1
        for k in range(5):
            sparsity[2 * rows + axis, 6 * cameras + 5 * wand_frame + k] = 1
    lf_rows = 2 * len(wand_pixel) + 2 * np.arange(len(lf_pixel))
    for axis in range(2):
        for k in range(6):
            sparsity[lf_rows + axis, 6 * lf_camera + k] = 1
    fit = least_squares(residuals, start, jac_sparsity=sparsity, method="trf", x_scale="jac")
    poses = fit.x[: 6 * cameras].reshape(cameras, 6)
    solved = [c.with_pose(poses[i, :3], poses[i, 3:]) for i, c in enumerate(first)]
    wand_error = fit.fun[: 2 * len(wand_pixel)].reshape(-1, 2)
    rms = {
        c.name: float(np.sqrt(np.mean(np.sum(wand_error[wand_camera == i] ** 2, axis=1))))
        if np.any(wand_camera == i)
        else math.nan
        for i, c in enumerate(solved)
    }
    return CalibrationResult(solved, rms, len(frames))


def _project(
    rotations: FloatArray,
    translations: FloatArray,
    intrinsics: list[Intrinsics],
    camera: np.ndarray,
    world: FloatArray,
) -> FloatArray:
    local: FloatArray = np.einsum("nij,nj->ni", rotations[camera], world) + translations[camera]
    normalised = local[:, :2] / local[:, 2:3]
    pixels = np.empty_like(normalised)
    for c, lens in enumerate(intrinsics):
        mine = camera == c
        if mine.any():
            pixels[mine] = lens.distort(normalised[mine])
    return pixels


def save_calibration(path: str | Path, cameras: Sequence[Camera], rms_px: Mapping[str, float] | None = None) -> None:
    """Write ``cameras`` as a calibration file, replacing ``path`` only once the file is whole."""
    lines = ["# capd camera calibration: intrinsics and world-to-camera poses (metres, radians)", ""]
    for camera in cameras:
        lens = camera.intrinsics
        lines += [
            "[[camera]]",
            f"name = {_toml_string(camera.name)}",
            f"width = {lens.width}",
            f"height = {lens.height}",
            f"fx = {lens.fx!r}",
            f"fy = {lens.fy!r}",
            f"cx = {lens.cx!r}",
            f"cy = {lens.cy!r}",
            f"distortion = [{', '.join(repr(float(k)) for k in lens.distortion)}]",
            f"rotvec = [{', '.join(repr(float(k)) for k in camera.rotvec)}]",
            f"translation = [{', '.join(repr(float(k)) for k in camera.translation)}]",
        ]
        if rms_px is not None and camera.name in rms_px and math.isfinite(rms_px[camera.name]):
            lines.append(f"rms_px = {rms_px[camera.name]!r}")
        lines.append("")
    write_text_atomically(path, "\n".join(lines), force=True)  # ``capd calibrate`` asks for --force


def _toml_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def load_calibration(path: str | Path) -> list[Camera]:
    """The cameras of a calibration file; ``FormatError`` naming the file and what is wrong."""
    where = str(path)
    try:
        document = tomllib.loads(read_text(path, "a calibration"))  # a regular file only: never /dev/zero
    except tomllib.TOMLDecodeError as exc:
        raise FormatError(where, f"not TOML: {exc}") from exc
    except RecursionError:  # tomllib recurses into nested tables and lists
        raise FormatError(where, "nested too deep to be a calibration") from None
    tables = document.get("camera")
    if not isinstance(tables, list) or not tables:
        raise FormatError(where, "no [[camera]] tables")
    cameras: list[Camera] = []
    for index, table in enumerate(tables):
        cameras.append(_camera_from_table(where, index, table))
    names = [c.name for c in cameras]
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise FormatError(where, f"camera name(s) listed twice: {', '.join(duplicates)}")
    return cameras


def _camera_from_table(where: str, index: int, table: Any) -> Camera:
    def number(key: str) -> float:
        value = table.get(key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise FormatError(where, f"camera {index + 1}: {key} must be a number")
        return float(value)

    def numbers(key: str, count: int) -> tuple[float, ...]:
        value = table.get(key)
        if (
            not isinstance(value, list)
            or len(value) != count
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        ):
            raise FormatError(where, f"camera {index + 1}: {key} must be a list of {count} numbers")
        return tuple(float(v) for v in value)

    name = table.get("name")
    if not isinstance(name, str) or not name:
        raise FormatError(where, f"camera {index + 1}: name must be a non-empty string")
    width, height = number("width"), number("height")
    if width < 1 or height < 1 or width != int(width) or height != int(height):
        raise FormatError(where, f"camera {name}: width and height must be positive integers")
    k1, k2, p1, p2, k3 = numbers("distortion", 5)
    lens = Intrinsics(
        int(width), int(height), number("fx"), number("fy"), number("cx"), number("cy"), (k1, k2, p1, p2, k3)
    )
    rx, ry, rz = numbers("rotvec", 3)
    tx, ty, tz = numbers("translation", 3)
    return Camera(name, lens, (rx, ry, rz), (tx, ty, tz))


def read_blob_csv(path: str | Path) -> dict[str, list[FloatArray]]:
    """A blob recording: CSV rows ``frame,camera,u,v`` (a header line first), frames numbered
    from 0; every camera gets every frame, empty where it saw nothing. ``FormatError`` on a
    malformed row, naming the line."""
    where = str(path)
    rows: list[tuple[int, str, float, float]] = []
    try:
        with open(path, encoding="utf-8") as handle:
            lines = handle.read().splitlines()
    except OSError as exc:
        raise FormatError(where, f"cannot read: {exc.strerror or exc}") from exc
    if not lines or [c.strip() for c in lines[0].split(",")] != ["frame", "camera", "u", "v"]:
        raise FormatError(where, "the first line must be the header frame,camera,u,v")
    for number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = [c.strip() for c in line.split(",")]
        try:
            if len(cells) != 4 or not cells[1]:
                raise ValueError
            rows.append((int(cells[0]), cells[1], float(cells[2]), float(cells[3])))
        except ValueError:
            raise FormatError(where, f"line {number}: expected frame,camera,u,v, got {line!r}") from None
        if rows[-1][0] < 0:
            raise FormatError(where, f"line {number}: frame numbers start at 0")
    frames = 1 + max((r[0] for r in rows), default=-1)
    cameras = sorted({r[1] for r in rows})
    points: dict[str, list[list[tuple[float, float]]]] = {c: [[] for _ in range(frames)] for c in cameras}
    for frame, camera, u, v in rows:
        points[camera][frame].append((u, v))
    return {c: [np.asarray(f, dtype=float).reshape(-1, 2) for f in points[c]] for c in cameras}

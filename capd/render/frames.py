"""A scene drawn frame by frame with matplotlib's Agg backend: PNG frames, a GIF, or a video; no scene logic.

Each frame is projected by ``capd.render.scene.Camera`` and drawn in 2-D (floor grid, bones,
joints, markers; filled markers in their own colour), so the picture and the camera agree to the
pixel. A GIF is written with Pillow (which matplotlib brings); a video by piping the frames to
``ffmpeg`` when it is installed (MP4 and MOV fragmented, so they stream from a pipe). Every
file goes through ``capd.files.write_atomically``: an existing file is never left half written.
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.image import imsave
from PIL import Image

from capd.errors import FormatError, UsageError
from capd.files import write_atomically
from capd.frame import FloatArray
from capd.render.scene import Camera, Scene, floor_grid
from capd.takes.model import ProgressCallback

BONE_COLOUR = "#d62728"
MARKER_COLOUR = "#1f77b4"
FILLED_COLOUR = "#ff7f0e"
GRID_COLOUR = "#c8c8c8"


class FrameDrawer:
    """Draws frames of one scene from one camera; ``draw(t)`` returns RGB pixels (H, W, 3)."""

    def __init__(self, scene: Scene, camera: Camera) -> None:
        self.scene = scene
        self.camera = camera
        dpi = 100
        self.figure = Figure(figsize=(camera.width / dpi, camera.height / dpi), dpi=dpi, facecolor="white")
        self.canvas = FigureCanvasAgg(self.figure)  # Agg, whatever backend pyplot would pick
        axes = self.figure.add_axes((0.0, 0.0, 1.0, 1.0))
        axes.set_xlim(0, camera.width)
        axes.set_ylim(camera.height, 0)
        axes.set_axis_off()
        grid = [np.stack(segment) for segment in floor_grid(camera)]
        grid_px = [camera.project(segment)[0] for segment in grid]
        visible = [px for px, segment in zip(grid_px, grid, strict=True) if np.all(camera.project(segment)[1] > 0.1)]
        axes.add_collection(LineCollection(visible, colors=GRID_COLOUR, linewidths=0.8, zorder=1))
        self.bones = LineCollection([], colors=BONE_COLOUR, linewidths=3.0, zorder=3)
        axes.add_collection(self.bones)
        self.joints = axes.scatter([], [], s=14, c=BONE_COLOUR, zorder=4)
        self.markers = axes.scatter([], [], s=10, c=MARKER_COLOUR, zorder=5)
        self.filled = axes.scatter([], [], s=16, c=FILLED_COLOUR, zorder=6)
        self.label = axes.text(8, 18, "", fontsize=9, color="#333333", zorder=7)

    def draw(self, frame: int) -> FloatArray:
        scene, camera = self.scene, self.camera
        joints_px, _ = camera.project(scene.joints[frame]) if scene.joints.shape[1] else (np.zeros((0, 2)), None)
        ok = scene.joints_valid[frame] if scene.joints.shape[1] else np.zeros(0, dtype=bool)
        segments = [joints_px[[a, b]] for a, b in scene.bones if ok[a] and ok[b]]
        self.bones.set_segments(segments)
        self.joints.set_offsets(joints_px[ok] if len(ok) else np.zeros((0, 2)))
        if scene.markers.shape[1]:
            markers_px, _ = camera.project(scene.markers[frame])
            seen = scene.markers_valid[frame]
            filled = scene.markers_filled[frame] & seen
            self.markers.set_offsets(markers_px[seen & ~filled])
            self.filled.set_offsets(markers_px[filled])
        self.label.set_text(f"frame {frame}  {frame / scene.rate_hz:.2f} s")
        self.canvas.draw()  # type: ignore[no-untyped-call]  # matplotlib's Agg canvas is not annotated
        rgba = self.canvas.buffer_rgba()  # type: ignore[no-untyped-call]
        pixels: FloatArray = np.asarray(rgba)[..., :3].copy()
        return pixels


def frame_numbers(count: int, start: int, end: int | None, step: int) -> list[int]:
    last = count if end is None else min(end, count)
    if count == 0 or start >= last:
        raise UsageError(f"no frames to draw: the take has {count}, asked for {start}..{last}")
    return list(range(start, last, max(step, 1)))


def _frames(drawer: FrameDrawer, numbers: list[int], progress: ProgressCallback | None) -> Iterator[FloatArray]:
    for done, frame in enumerate(numbers, start=1):
        yield drawer.draw(frame)
        if progress is not None:
            progress(done, len(numbers))


def write_png_frames(
    drawer: FrameDrawer, numbers: list[int], folder: Path, *, force: bool, progress: ProgressCallback | None = None
) -> list[Path]:
    """One PNG per frame, ``frame_00000.png`` (the take's frame number), into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / f"frame_{n:05d}.png" for n in numbers]
    clash = next((p for p in paths if p.exists()), None)
    if clash is not None and not force:
        raise FormatError(str(clash), "exists already (use --force to overwrite)")
    for path, pixels in zip(paths, _frames(drawer, numbers, progress), strict=True):
        write_atomically(path, _png_writer(pixels), force)
    return paths


def _png_writer(pixels: FloatArray) -> Callable[[BinaryIO], None]:
    def write(handle: BinaryIO) -> None:
        imsave(handle, pixels, format="png")

    return write


def write_gif(
    drawer: FrameDrawer,
    numbers: list[int],
    path: Path,
    fps: float,
    *,
    force: bool,
    progress: ProgressCallback | None = None,
) -> None:
    frames = _frames(drawer, numbers, progress)
    images = [Image.fromarray(pixels).convert("P", palette=Image.Palette.ADAPTIVE) for pixels in frames]
    duration = max(round(1000.0 / fps), 20)

    def save(handle: BinaryIO) -> None:
        images[0].save(handle, format="GIF", save_all=True, append_images=images[1:], duration=duration, loop=0)

    write_atomically(path, save, force)


def write_video(
    drawer: FrameDrawer,
    numbers: list[int],
    path: Path,
    fps: float,
    *,
    force: bool,
    progress: ProgressCallback | None = None,
) -> None:
    """An H.264 MP4 (or whatever ffmpeg makes of the suffix) from raw frames piped to ffmpeg."""
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg is None:
        raise UsageError(
            f"{path}: writing video needs ffmpeg (apt-get install ffmpeg); a .gif or a folder works without"
        )
    width, height = drawer.camera.width, drawer.camera.height

    container = _container(path)

    def encode(handle: BinaryIO) -> None:
        command = [ffmpeg, "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{width}x{height}"]
        command += ["-r", f"{fps:g}", "-i", "-", "-pix_fmt", "yuv420p"]
        if container in ("mp4", "mov"):
            command += ["-movflags", "frag_keyframe+empty_moov"]
        command += ["-f", container, "pipe:1"]
        with subprocess.Popen(command, stdin=subprocess.PIPE, stdout=handle, stderr=subprocess.PIPE) as encoder:
            assert encoder.stdin is not None
            try:
                for pixels in _frames(drawer, numbers, progress):
                    encoder.stdin.write(np.ascontiguousarray(pixels, dtype=np.uint8).tobytes())
            finally:
                encoder.stdin.close()
            problem = encoder.stderr.read().decode(errors="replace") if encoder.stderr else ""
            if encoder.wait() != 0:
                raise FormatError(str(path), f"ffmpeg failed: {problem.strip()[:300]}")

    write_atomically(path, encode, force)


def _container(path: Path) -> str:
    return {".mp4": "mp4", ".mkv": "matroska", ".mov": "mov", ".webm": "webm", ".avi": "avi"}.get(
        path.suffix.lower(), "mp4"
    )

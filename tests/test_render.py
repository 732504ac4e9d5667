"""Pictures checked by their pixels: rendered frames, POV-Ray renders, GIF, video and plots."""

from __future__ import annotations

import io
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageSequence

from capd.cli import main
from capd.formats.convert import load
from capd.progress import ProgressBar
from capd.render.curves import plot_curves
from capd.render.povray import scene_text
from capd.render.scene import Camera, Scene, scene_of
from capd.skeleton import load_sdf
from capd.takes.model import TimeMarker
from capd.takes.writer import write_take

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
WALK = DATA / "c3d" / "cmu_85_02.c3d"
BANDAI = DATA / "bvh" / "bandai_walk_normal_002.bvh"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"real takes not found at {DATA}")


def _scene_and_camera(size: tuple[int, int] = (640, 480)) -> tuple[Scene, Camera]:
    scene = scene_of(load(WALK), load_sdf("cmu-41"))
    return scene, Camera.framing(scene.all_points(), 30.0, 15.0, size)


def _pixels(source: Path | io.BytesIO) -> np.ndarray:
    with Image.open(source) as image:
        return np.asarray(image.convert("RGB"))


def _red(pixels: np.ndarray) -> np.ndarray:
    r, g, b = (pixels[..., k].astype(int) for k in range(3))
    result: np.ndarray = (r > 120) & (r > 2 * g) & (r > 2 * b)
    return result


def _bone_hits(pixels: np.ndarray, scene: Scene, camera: Camera, frame: int, radius: int = 2) -> float:
    """The share of bone midpoints with a red pixel within ``radius`` of where the camera puts them."""
    projected, _ = camera.project(scene.joints[frame])
    red = _red(pixels)
    hits = 0
    for a, b in scene.bones:
        x, y = np.rint((projected[a] + projected[b]) / 2.0).astype(int)
        window = red[max(y - radius, 0) : y + radius + 1, max(x - radius, 0) : x + radius + 1]
        hits += bool(window.any())
    return hits / len(scene.bones)


def _red_outside_the_figure(pixels: np.ndarray, scene: Scene, camera: Camera, frame: int, margin: int) -> int:
    projected, _ = camera.project(scene.joints[frame])
    low, high = projected.min(axis=0) - margin, projected.max(axis=0) + margin
    red = _red(pixels)
    ys, xs = np.nonzero(red)
    outside = (xs < low[0]) | (xs > high[0]) | (ys < low[1]) | (ys > high[1])
    return int(outside.sum())


@needs_data
def test_rendered_frames_show_the_skeleton_where_the_camera_puts_it(tmp_path: Path) -> None:
    out = tmp_path / "frames"
    assert main(["render", str(WALK), "--sdf", "cmu-41", "-o", f"{out}/", "--every", "400"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["frame_00000.png", "frame_00400.png", "frame_00800.png"]
    scene, camera = _scene_and_camera()
    for frame in (0, 400, 800):
        pixels = _pixels(out / f"frame_{frame:05d}.png")
        assert pixels.shape == (480, 640, 3)
        assert _bone_hits(pixels, scene, camera, frame) > 0.9
        assert _red_outside_the_figure(pixels, scene, camera, frame, margin=6) == 0
        assert (pixels[5, 600] > 240).all()  # the sky corner is background


@needs_data
def test_a_gif_of_the_bvh_walk_has_its_frames_and_the_figure(tmp_path: Path) -> None:
    out = tmp_path / "walk.gif"
    assert main(["render", str(BANDAI), "-o", str(out)]) == 0
    with Image.open(out) as gif:
        images = [np.asarray(image.convert("RGB")) for image in ImageSequence.Iterator(gif)]
    assert len(images) == 16  # 31 frames at 30 Hz, every 2nd: at most 30 frames a second of the take
    scene = scene_of(load(BANDAI))
    camera = Camera.framing(scene.all_points(), 30.0, 15.0, (640, 480))
    assert _bone_hits(images[3], scene, camera, 6) > 0.9


@pytest.mark.external
@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="ffmpeg is not installed (apt-get install ffmpeg)")
@needs_data
def test_a_video_decodes_to_frames_that_show_the_figure(tmp_path: Path) -> None:
    out = tmp_path / "walk.mp4"
    assert main(["render", str(WALK), "--sdf", "cmu-41", "-o", str(out), "--end", "120"]) == 0
    first = tmp_path / "first.png"
    ffmpeg = shutil.which("ffmpeg")
    assert ffmpeg is not None
    subprocess.run([ffmpeg, "-loglevel", "error", "-i", str(out), "-frames:v", "1", str(first)], check=True)
    pixels = _pixels(first)
    assert pixels.shape == (480, 640, 3)
    scene, camera = _scene_and_camera()
    assert _bone_hits(pixels, scene, camera, 0, radius=3) > 0.8


@pytest.mark.external
@pytest.mark.skipif(shutil.which("povray") is None, reason="povray is not installed (apt-get install povray)")
@needs_data
def test_povray_renders_a_capd_scene_with_the_figure_where_the_camera_puts_it(tmp_path: Path) -> None:
    assert main(["render", str(WALK), "--sdf", "cmu-41", "--pov", str(tmp_path), "--start", "400", "--end", "401"]) == 0
    scene_file = tmp_path / "frame_00400.pov"
    image = tmp_path / "frame_00400.png"
    povray = shutil.which("povray")
    assert povray is not None
    command = [povray, f"+I{scene_file}", f"+O{image}", "+W640", "+H480", "-D", "-V", "+FN"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    pixels = _pixels(image)
    scene, camera = _scene_and_camera()
    assert _bone_hits(pixels, scene, camera, 400, radius=3) > 0.9
    assert _red_outside_the_figure(pixels, scene, camera, 400, margin=12) == 0


def test_a_povray_scene_states_capds_camera_in_povrays_axes() -> None:
    joints = np.array([[[1.0, 2.0, 3.0], [1.0, 2.0, 4.0]]])
    scene = Scene(
        30.0,
        np.zeros((1, 0, 3)),
        np.zeros((1, 0), bool),
        np.zeros((1, 0), bool),
        joints,
        np.ones((1, 2), bool),
        [(0, 1)],
    )
    camera = Camera((1.0, 2.0, 3.5), 0.0, 0.0, 4.0, 50.0, 640, 480)
    text = scene_text(scene, camera, 0)
    assert "location <5.00000, 3.50000, 2.00000>" in text  # capd (x, y, z) → POV-Ray <x, z, y>
    assert "look_at <1.00000, 3.50000, 2.00000>" in text
    assert "cylinder { <1.00000, 3.00000, 2.00000>, <1.00000, 4.00000, 2.00000>" in text


@needs_data
def test_plot_marks_time_markers_and_filled_samples(tmp_path: Path) -> None:
    data = load(WALK)
    knee = data.header.layout.names.index("Male:LKNE")
    data.frames.filled[300:360, knee] = True
    data.header.markers = [TimeMarker("LeftFootStrike", 2.0)]
    take = tmp_path / "walk.take"
    write_take(take, data)
    out = tmp_path / "curves.png"
    assert main(["plot", str(take), "--joints", "left_knee,Male:LKNE", "--sdf", "cmu-41", "-o", str(out)]) == 0
    pixels = _pixels(out)
    figure = plot_curves(load(take), ["left_knee", "Male:LKNE"], load_sdf("cmu-41"))
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    assert np.array_equal(_pixels(buffer), pixels)
    height = pixels.shape[0]
    axes = figure.axes[1]
    time = np.arange(len(data.frames)) / 120.0

    def pixel(t: float, value: float) -> tuple[int, int]:
        x, y = axes.transData.transform((t, value))
        return round(x), round(height - y)

    def colour_near(x: int, y: int, colour: tuple[int, int, int], radius: int = 2) -> bool:
        window = pixels[y - radius : y + radius + 1, x - radius : x + radius + 1].astype(int)
        return bool((np.abs(window - np.array(colour)).sum(axis=-1) < 60).any())

    z = data.frames.positions[:, knee, 2]
    assert colour_near(*pixel(time[330], z[330]), (0xFF, 0x7F, 0x0E))  # a filled sample: orange
    assert not colour_near(*pixel(time[100], z[100]), (0xFF, 0x7F, 0x0E))  # a measured one is not
    assert colour_near(*pixel(time[100], z[100]), (0x9D, 0x67, 0xBD), radius=3)  # its z curve
    x, _ = pixel(2.0, 0.0)
    top, bottom = (pixel(1.0, v)[1] for v in axes.get_ylim()[::-1])
    column = pixels[top + 20 : bottom - 5, x - 1 : x + 2].astype(int)
    grey = (np.abs(column - 0x55).max(axis=-1) < 40).any(axis=1)
    assert grey.mean() > 0.4  # the time marker's dashed line runs down the axes


def test_plot_refuses_an_unknown_joint_with_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    if not WALK.exists():
        pytest.skip(f"real takes not found at {DATA}")
    out = tmp_path / "x.png"
    assert main(["plot", str(WALK), "--joints", "elbow_of_nobody", "-o", str(out)]) == 2
    assert "elbow_of_nobody" in capsys.readouterr().err
    assert not out.exists()


def test_progress_bar_shows_only_on_a_terminal_and_after_a_second() -> None:
    now = [0.0]
    shown = io.StringIO()
    bar = ProgressBar("rendering", enabled=True, stream=shown, clock=lambda: now[0])
    bar(1, 10)
    assert shown.getvalue() == ""  # under a second: nothing yet
    now[0] = 1.5
    bar(5, 10)
    assert "rendering [" in shown.getvalue() and "5/10" in shown.getvalue()
    bar.finish()
    assert shown.getvalue().endswith("\n")
    quiet = io.StringIO()  # a StringIO is not a terminal
    off = ProgressBar("rendering", stream=quiet, clock=lambda: now[0] + 10)
    off(5, 10)
    off.finish()
    assert quiet.getvalue() == ""

"""A C3D's analog channels and events through every motion operation, read back with ezc3d; recipes' library names."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import ezc3d
import numpy as np
import pytest

from capd.cli import main
from capd.errors import FormatError
from capd.formats.c3d import Analog
from capd.formats.c3d_params import FLOAT, Parameter, Parameters
from capd.formats.c3d_take import take_analog
from capd.formats.convert import load
from capd.motion import blending, joining, timing
from capd.motion.clip import Motion, from_take
from capd.takes.writer import write_take

PIG = "c3d/PiG_Motion-FlatFoot-Full.c3d"  # 315 frames at 100 Hz, 38 analog channels at 1000 Hz, gait events
WALK = "bvh/bandai_walk_normal_002.bvh"


def run(*words: str | Path) -> int:
    return main(["motion", *(str(w) for w in words)])


def analog_of(path: Path) -> np.ndarray:
    """(channels, samples) as ezc3d reads them (with the file's scales applied)."""
    values: np.ndarray = ezc3d.c3d(str(path))["data"]["analogs"][0]
    return values


def event_seconds(path: Path) -> np.ndarray:
    """EVENT:TIMES' seconds (ezc3d gives some files' (2, n) minutes and seconds flattened)."""
    times = np.asarray(ezc3d.c3d(str(path))["parameters"]["EVENT"]["TIMES"]["value"])
    seconds: np.ndarray = times.reshape(-1, 2)[:, 1] if times.ndim == 1 else times[1]
    return seconds


def analog_rate(path: Path) -> float:
    return float(ezc3d.c3d(str(path))["parameters"]["ANALOG"]["RATE"]["value"][0])


@pytest.fixture
def pig(shared_data: Path) -> Path:
    return shared_data / PIG


def test_cut_keeps_the_analog_samples_of_its_frames_exactly(pig: Path, tmp_path: Path) -> None:
    source = analog_of(pig)
    assert source.shape == (38, 3150)
    out = tmp_path / "piece.c3d"
    assert run("cut", pig, "-o", out, "--from", "1", "--to", "2.5") == 0  # frames 100 to 249
    piece = analog_of(out)
    assert piece.shape == (38, 1500)
    np.testing.assert_array_equal(piece, source[:, 1000:2500])
    labels = [ezc3d.c3d(str(path))["parameters"]["ANALOG"]["LABELS"]["value"] for path in (out, pig)]
    assert labels[0] == labels[1]
    events = [(m.name, round(m.time_s, 6)) for m in load(pig).header.markers if 1 <= m.time_s < 2.5]
    assert events
    assert [(m.name, round(m.time_s + 1, 6)) for m in load(out).header.markers] == events
    header = [ezc3d.c3d(str(path))["header"]["points"]["first_frame"] for path in (pig, out)]
    assert header[1] == header[0] + 100  # the piece keeps the trial's frame numbers (ezc3d counts from 0)
    trial, piece_times = (event_seconds(path) for path in (pig, out))
    assert np.isin(np.round(piece_times, 4), np.round(trial, 4)).all()  # the trial's own event times
    assert len(piece_times) == len(events)


def test_concat_of_two_cuts_gives_the_whole_analog_and_events_back(pig: Path, tmp_path: Path) -> None:
    first, second, whole = tmp_path / "a.c3d", tmp_path / "b.c3d", tmp_path / "ab.c3d"
    assert run("cut", pig, "-o", first, "--to", "123f") == 0
    assert run("cut", pig, "-o", second, "--from", "123f") == 0
    assert run("concat", first, second, "-o", whole) == 0
    np.testing.assert_array_equal(analog_of(whole), analog_of(pig))
    original = [(m.name, round(m.time_s, 6)) for m in load(pig).header.markers]
    assert [(m.name, round(m.time_s, 6)) for m in load(whole).header.markers] == original


def test_resample_keeps_every_channel_with_the_right_sample_count(pig: Path, tmp_path: Path) -> None:
    source = analog_of(pig)
    half, odd = tmp_path / "half.c3d", tmp_path / "odd.c3d"
    assert run("resample", pig, "-o", half, "--rate", "50") == 0
    frames = ezc3d.c3d(str(half))["data"]["points"].shape[2]
    assert frames == 158
    analog = analog_of(half)
    assert analog.shape == (38, frames * 20)  # 1000 Hz is 20 samples per 50 Hz frame: the rate is kept
    assert analog_rate(half) == 1000
    np.testing.assert_array_equal(analog[:, :3150], source)  # the recorded samples, not re-sampled ones
    assert run("resample", pig, "-o", odd, "--rate", "70") == 0
    frames = ezc3d.c3d(str(odd))["data"]["points"].shape[2]
    analog = analog_of(odd)
    assert analog.shape == (38, frames * 10)  # 1000 Hz is no multiple of 70 Hz: 10 samples per frame
    assert analog_rate(odd) == pytest.approx(700)
    times = np.arange(source.shape[1]) / 1000
    at = np.arange(analog.shape[1]) / 700
    inside = at <= times[-1]
    for channel in (0, 17, 37):
        np.testing.assert_allclose(
            analog[channel, inside], np.interp(at[inside], times, source[channel]), atol=1e-4 * np.ptp(source[channel])
        )


def test_warp_retimes_the_analog_through_the_same_map(pig: Path, tmp_path: Path) -> None:
    source = analog_of(pig)
    same, slow = tmp_path / "same.c3d", tmp_path / "slow.c3d"
    assert run("warp", pig, "-o", same, "--key", "1:1", "--key", "2:2") == 0
    np.testing.assert_array_equal(analog_of(same), source)
    assert run("warp", pig, "-o", slow, "--key", "1:2") == 0  # first second at half speed, then normal
    warped = analog_of(slow)
    assert warped.shape == (38, 4150)
    np.testing.assert_array_equal(warped[:, ::2][:, :1000], source[:, :1000])  # output 2 ms = source 1 ms
    np.testing.assert_array_equal(warped[:, 2000:], source[:, 1000:])  # after the key, sample for sample
    original = load(pig).header.markers
    moved = [m.time_s for m in load(slow).header.markers]
    expected = [2 * m.time_s if m.time_s < 1 else m.time_s + 1 for m in original]
    np.testing.assert_allclose(moved, expected, atol=1e-5)


def test_filter_and_a_take_output_keep_the_analog(pig: Path, tmp_path: Path) -> None:
    smooth, take = tmp_path / "smooth.c3d", tmp_path / "piece.take"
    assert run("filter", pig, "-o", smooth, "--lowpass", "6") == 0
    np.testing.assert_array_equal(analog_of(smooth), analog_of(pig))
    assert run("cut", pig, "-o", take, "--from", "50f", "--to", "60f") == 0
    carried = take_analog(load(take), [])
    source = take_analog(load(pig), [])
    assert carried is not None and source is not None
    np.testing.assert_array_equal(carried.samples, source.samples[500:600])
    assert run("cut", take, "-o", tmp_path / "again.c3d") == 0
    np.testing.assert_array_equal(analog_of(tmp_path / "again.c3d"), analog_of(pig)[:, 500:600])


def test_concat_refuses_operands_whose_analog_channels_differ(
    pig: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = load(pig)
    layout = data.header.source["c3d"]["analog"]
    renamed = layout["labels"][0]
    layout["labels"] = ["Fx9", *layout["labels"][1:]]
    relabelled = tmp_path / "relabelled.take"
    write_take(relabelled, data)
    out = tmp_path / "joined.c3d"
    assert run("concat", pig, relabelled, "-o", out) == 2
    line = capsys.readouterr().err.strip()
    assert "relabelled.take: its analog channels differ from" in line
    assert f"lacks {renamed};" in line and "has Fx9 that" in line
    assert len(line.splitlines()) == 1
    assert not out.exists()


def test_concat_refuses_operands_whose_analog_calibration_differs(
    pig: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = load(pig)
    carried = data.header.source["c3d"]
    parameters = Parameters.from_json(carried["parameters"])
    analog = parameters.group("ANALOG")
    assert analog is not None
    analog.set(Parameter.of_number("GEN_SCALE", FLOAT, 2.0, "another amplifier gain"))
    carried["parameters"] = parameters.to_json()
    other = tmp_path / "other-gain.take"
    write_take(other, data)
    assert run("concat", pig, other, "-o", tmp_path / "joined.c3d") == 2
    line = capsys.readouterr().err.strip()
    assert "other-gain.take: its analog channels differ from" in line
    assert "and 32 more have another offset or scale" in line
    assert not (tmp_path / "joined.c3d").exists()
    assert run("concat", pig, pig, "-o", tmp_path / "twice.c3d") == 0  # one file's calibration is its own


def _with_analog(motion: Motion, per_frame: int = 4) -> Motion:
    """``motion`` with two analog channels numbering its samples (so each sample says where it came from)."""
    count = motion.frame_count * per_frame
    samples = np.stack([np.arange(count), -np.arange(count)], axis=1).astype(np.float32)
    return motion.replace(analog=Analog(samples, per_frame, ["EMG1", "EMG2"], motion.rate_hz * per_frame))


def _blocks(motion: Motion) -> np.ndarray:
    assert motion.analog is not None
    return motion.analog.samples[:, 0].reshape(motion.frame_count, motion.analog.per_frame)


def test_transition_cyclify_and_blend_carry_recorded_samples_frame_by_frame(shared_data: Path) -> None:
    walk = _with_analog(from_take(load(shared_data / WALK), "walk"))
    assert walk.frame_count == 31
    first, second = timing.cut(walk, 0, "20f"), timing.cut(walk, "10f")
    window = joining.transition(first, second, 5 / walk.rate_hz)
    blocks = _blocks(window)
    assert blocks.shape == (5, 4)
    assert np.all(np.diff(blocks, axis=1) == 1)  # whole recorded frames
    np.testing.assert_array_equal(blocks[:, 0] / 4, [15, 16, 12, 13, 14])  # the nearer operand's frame
    loop = joining.cyclify(walk, 0.25)
    assert _blocks(loop).shape == (loop.frame_count, 4)
    assert np.all(np.diff(_blocks(loop), axis=1) == 1)
    joined = joining.concatenate(first, second, 0.1)
    assert _blocks(joined).shape == (joined.frame_count, 4)
    assert walk.analog is not None
    louder = walk.replace(analog=dataclasses.replace(walk.analog, samples=walk.analog.samples * 10))
    blend = blending.blend([walk, louder], [0.3, 0.7])
    np.testing.assert_array_equal(_blocks(blend), _blocks(walk))  # the first's, whose file the result keeps
    bare = dataclasses.replace(second, analog=None)
    with pytest.raises(FormatError, match=r"has no analog channels, .* has 2 \(EMG1, EMG2\)"):
        joining.concatenate(first, bare)


def test_compose_finds_bare_names_in_the_takes_folder(
    shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    takes, elsewhere = tmp_path / "takes", tmp_path / "recipes"
    takes.mkdir()
    elsewhere.mkdir()
    shutil.copyfile(shared_data / WALK, takes / "walk.bvh")
    assert main(["convert", str(shared_data / WALK), str(takes / "walk2.take")]) == 0
    recipe = elsewhere / "scratch.toml"
    recipe.write_text(
        '[nodes.a]\nop = "cut"\ninputs = ["walk.bvh"]\nto = "15f"\n\n'
        '[nodes.b]\nop = "cut"\ninputs = ["walk2"]\nfrom = "15f"\nto = "30f"\n\n'
        '[nodes.joined]\nop = "concat"\ninputs = ["a", "b"]\n'
    )
    out = elsewhere / "joined.bvh"
    assert run("compose", recipe, "-o", out, "--takes", takes) == 0
    written = from_take(load(out), "joined")
    expected = timing.cut(from_take(load(shared_data / WALK), "walk"), 0, "30f")
    assert written.frame_count == 30
    alike = np.abs(np.sum(written.rotations * expected.rotations, axis=-1))  # q and -q are one rotation
    np.testing.assert_allclose(alike[:15], 1.0, atol=1e-6)  # walk.bvh from the takes folder
    np.testing.assert_allclose(alike[15:, 2:], 1.0, atol=1e-6)  # walk2.take there, below the moved body
    shutil.copyfile(shared_data / WALK, elsewhere / "walk.bvh")  # a file beside the recipe comes first
    assert run("compose", recipe, "-o", out, "--takes", takes, "--force") == 0
    recipe.write_text('[nodes.a]\nop = "cut"\ninputs = ["nowhere.bvh"]\n')
    assert run("compose", recipe, "-o", elsewhere / "x.bvh", "--takes", takes) == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert "nowhere.bvh: no such file, nor a motion of that name in the takes folder" in line
    assert str(takes) in line
    assert run("mark", "walk2", "--add", "beat@0.5", "--takes", takes) == 0  # the single commands too
    assert [(m.name, m.time_s) for m in load(takes / "walk2.take").header.markers] == [("beat", 0.5)]

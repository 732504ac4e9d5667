"""C3D files another lab's writer made: built with ezc3d, read by capd, compared with ezc3d, carried through.

ezc3d writes what these files hold (events, force platforms, analog channels at ten times the
point rate and more than 255 of them, more than 255 points, parameters of every type and shape,
long labels, an empty group, missing samples, no frames at all, analog channels and no points).
capd must read each one without a warning (but where ezc3d's header contradicts its parameters:
then with the warning saying which it took, the value ezc3d takes), give ezc3d's values point by
point and channel by channel, and keep every group it does not own byte-identical in value through ``capd convert``
(to a take and back, and C3D to C3D) and ``capd fill``; ezc3d must read what capd wrote.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import ezc3d
import numpy as np
import pytest

from capd.cli import main
from capd.formats.c3d import analog_values, read_c3d
from capd.formats.convert import ConvertOptions, convert
from tests.test_c3d_files import _assert_points_match_ezc3d, assert_carried

POINT_RATE = 100.0
RATIO = 10  # analog samples per point frame
LONG = "Left_Anterior_Superior_Iliac_Spine_with_a_label_of_64_characters"


def _gait_file(path: Path, *, points: int, frames: int, analogs: int) -> None:
    """A gait-lab trial as ezc3d writes one: markers on smooth paths with gaps, analog channels,
    gait events, two force platforms and groups of every parameter kind."""
    c = ezc3d.c3d()
    labels = [LONG] + [f"M{i:03d}" for i in range(1, points)]
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([POINT_RATE])
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c["parameters"]["POINT"]["LABELS"]["value"] = labels[:255]
    if points > 255:
        c.add_parameter("POINT", "LABELS2", labels[255:])
    t = np.arange(frames) / POINT_RATE
    phase = np.linspace(0.0, 2 * np.pi, points, endpoint=False)[:, None]
    data = np.ones((4, points, frames))
    data[0] = 500.0 * np.cos(0.7 * t + phase)
    data[1] = 500.0 * np.sin(0.7 * t + phase)
    data[2] = 1000.0 + 100.0 * np.sin(2.1 * t + phase)
    data[:3, 3, 200:215] = np.nan  # a gap of 15 frames in one marker, after the live fill's warm-up
    data[:3, 7, 300:303] = np.nan
    c["data"]["points"] = data
    c["parameters"]["ANALOG"]["RATE"]["value"] = np.array([POINT_RATE * RATIO])
    channel_labels = [f"EMG{k:03d}" for k in range(analogs)]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = channel_labels[:255]
    if analogs > 255:
        c.add_parameter("ANALOG", "LABELS2", channel_labels[255:])
    samples = np.sin(np.arange(frames * RATIO)[None, :] / 37.0 + np.arange(analogs)[:, None]) * 2.5
    c["data"]["analogs"] = samples[None]
    for context, label, at in (("Left", "Foot Strike", 0.31), ("Right", "Foot Off", 0.52), ("General", "Start", 0.1)):
        c.add_event([0, at], context=context, label=label)
    c.add_parameter("FORCE_PLATFORM", "USED", 2)
    c.add_parameter("FORCE_PLATFORM", "TYPE", [2, 2])
    c.add_parameter("FORCE_PLATFORM", "ZERO", [1, 0])
    corners = np.arange(24, dtype=np.float64).reshape(3, 4, 2) * 12.5
    c.add_parameter("FORCE_PLATFORM", "CORNERS", corners)
    c.add_parameter("FORCE_PLATFORM", "ORIGIN", np.array([[0.1, -0.2, -40.0], [0.0, 0.3, -41.5]]).T)
    c.add_parameter("FORCE_PLATFORM", "CHANNEL", np.arange(1, 13, dtype=np.float64).reshape(6, 2))
    c.add_parameter("SUBJECTS", "NAMES", ["Participant_with_a_rather_long_name", "B"])
    c.add_parameter("SUBJECTS", "IS_STATIC", 0)
    c.add_parameter("SUBJECTS", "WEIGHT", 71.25)
    c.add_parameter("MANUFACTURER", "COMPANY", "Some Lab")
    c.add_parameter("MANUFACTURER", "VERSION_LABEL", "4.2 (build 17)")
    c.add_parameter("ODD", "CUBE", np.arange(2 * 3 * 4, dtype=np.float64).reshape(2, 3, 4) - 7)
    c.add_parameter("ODD", "FRACTIONS", np.array([1e-7, -3.5e9, 0.1]))
    c.add_parameter("ODD", "EMPTY_TEXT", "")
    c["parameters"]["EMPTY"] = {"__METADATA__": {"DESCRIPTION": "a group with no parameters", "IS_LOCKED": False}}
    c.write(str(path))


def _ezc3d_labels(group: Any) -> list[str]:
    """A group's LABELS and LABELS2 as ezc3d reads them."""
    return [*group["LABELS"]["value"], *(group["LABELS2"]["value"] if "LABELS2" in group else [])]


def _same_as_ezc3d(path: Path) -> None:
    """capd's reading of ``path`` is ezc3d's: labels, points, analog channels, events."""
    ours, theirs = read_c3d(path), ezc3d.c3d(str(path))
    assert ours.labels == _ezc3d_labels(theirs["parameters"]["POINT"])
    if ours.marker_count:
        _assert_points_match_ezc3d(path)
    analogs = theirs["data"]["analogs"][0].T
    if ours.analog is None:
        assert analogs.size == 0
    else:
        assert ours.analog.labels == _ezc3d_labels(theirs["parameters"]["ANALOG"])
        assert ours.analog.rate_hz == theirs["parameters"]["ANALOG"]["RATE"]["value"][0]
        np.testing.assert_allclose(analog_values(ours), analogs, rtol=1e-6, atol=1e-9)


def _kept_through(source: Path, written: Path) -> None:
    """``written`` holds ``source``'s every unowned group, its analog samples and its events."""
    original, back = read_c3d(source), read_c3d(written)
    assert_carried(original, back)
    assert back.warnings == []
    _same_as_ezc3d(written)
    before, after = ezc3d.c3d(str(source)), ezc3d.c3d(str(written))
    np.testing.assert_allclose(after["data"]["analogs"], before["data"]["analogs"], rtol=1e-6)
    for group in ("FORCE_PLATFORM", "EVENT", "SUBJECTS", "MANUFACTURER", "ODD", "EMPTY"):
        if group not in before["parameters"]:
            continue
        assert group in after["parameters"]
        for name, parameter in before["parameters"][group].items():
            if name != "__METADATA__":
                np.testing.assert_array_equal(np.asarray(after["parameters"][group][name]["value"]), parameter["value"])


@pytest.fixture(scope="module")
def gait(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("ezc3d") / "gait.c3d"
    _gait_file(path, points=300, frames=400, analogs=270)
    return path


def test_an_ezc3d_gait_file_reads_as_ezc3d_reads_it(gait: Path) -> None:
    _same_as_ezc3d(gait)
    data = read_c3d(gait)
    assert data.warnings == []
    assert data.marker_count == 300 and data.frame_count == 400
    assert data.labels[0] == LONG and len(LONG) == 64
    assert not data.valid[200:215, 3].any() and data.valid[:200, 3].all() and data.valid[215:, 3].all()
    assert data.analog is not None and data.analog.per_frame == RATIO and data.analog.channel_count == 270
    assert [(m.name, round(m.time_s, 6)) for m in data.events] == [
        ("General Start", 0.1),
        ("Left Foot Strike", 0.31),
        ("Right Foot Off", 0.52),
    ]
    assert data.parameters is not None
    empty = data.parameters.group("EMPTY")
    assert empty is not None and empty.parameters == {}
    cube = data.parameters.get("ODD:CUBE")
    assert cube is not None and cube.dimensions == (2, 3, 4)


def test_an_ezc3d_gait_file_keeps_every_group_through_a_take_and_back(gait: Path, tmp_path: Path) -> None:
    take, back = tmp_path / "gait.take", tmp_path / "back.c3d"
    convert(str(gait), str(take), ConvertOptions())
    convert(str(take), str(back), ConvertOptions())
    _kept_through(gait, back)


def test_an_ezc3d_gait_file_keeps_every_group_from_c3d_to_c3d(gait: Path, tmp_path: Path) -> None:
    out = tmp_path / "copy.c3d"
    convert(str(gait), str(out), ConvertOptions())
    _kept_through(gait, out)


@pytest.mark.parametrize("mode", ["offline", "live"])
def test_fill_of_an_ezc3d_gait_file_fills_its_gaps_and_keeps_every_group(
    gait: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], mode: str
) -> None:
    out = tmp_path / "filled.c3d"
    assert main(["fill", str(gait), "-o", str(out), "--mode", mode]) == 0
    assert "2 gaps found, 2 filled" in capsys.readouterr().out
    _kept_through(gait, out)
    filled = read_c3d(out)
    assert filled.valid[200:215, 3].all() and filled.valid[300:303, 7].all()


def _header_says_one_frame(path: Path, ours: list[str]) -> None:
    """ezc3d writes a header of frames 1 to 1 over no frames, and POINT:FRAMES 0 (which it reads by)."""
    assert ours == ["the header gives 1 frames, POINT:FRAMES 0: POINT:FRAMES was taken (the data section ends there)"]
    assert ezc3d.c3d(str(path))["parameters"]["POINT"]["FRAMES"]["value"][0] == 0


def test_an_ezc3d_file_of_no_frames_reads_and_converts(tmp_path: Path) -> None:
    source, take, back = tmp_path / "empty.c3d", tmp_path / "empty.take", tmp_path / "back.c3d"
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([POINT_RATE])
    c["parameters"]["POINT"]["LABELS"]["value"] = ["A", "B"]
    c["data"]["points"] = np.zeros((4, 2, 0))
    del c["data"]["rotations"]  # ezc3d's writer divides by the point frames for its (empty) rotations
    c.add_parameter("MANUFACTURER", "COMPANY", "Some Lab")
    c.write(str(source))
    data = read_c3d(source)
    assert data.frame_count == 0 and data.labels == ["A", "B"]
    _header_says_one_frame(source, data.warnings)
    convert(str(source), str(take), ConvertOptions())
    convert(str(take), str(back), ConvertOptions())
    again = ezc3d.c3d(str(back))
    assert again["data"]["points"].shape == (4, 2, 0)
    assert again["parameters"]["MANUFACTURER"]["COMPANY"]["value"] == ["Some Lab"]
    assert read_c3d(back).warnings == []  # capd writes the header of no frames consistently
    _kept_through(source, back)


def test_an_ezc3d_file_of_analog_channels_and_no_points_reads_as_ezc3d_reads_it(tmp_path: Path) -> None:
    source, back = tmp_path / "emg.c3d", tmp_path / "back.c3d"
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([POINT_RATE])
    c["parameters"]["ANALOG"]["RATE"]["value"] = np.array([2000.0])
    c["parameters"]["ANALOG"]["LABELS"]["value"] = ["EMG1", "EMG2", "EMG3"]
    c["data"]["analogs"] = np.random.default_rng(2).normal(size=(1, 3, 500))
    del c["data"]["rotations"]  # as above: ezc3d's writer divides by the point frames
    c.write(str(source))
    # ezc3d (1.7) writes no samples of an analog-only file: it reads back 3 channels of 0 frames,
    # and so does capd (analog-only files of other writers: test_c3d_files.py)
    data = read_c3d(source)
    _header_says_one_frame(source, data.warnings)
    assert ezc3d.c3d(str(source))["data"]["analogs"].shape == (1, 3, 0)
    assert data.marker_count == 0 and data.analog is not None and data.analog.channel_count == 3
    assert data.analog.per_frame == 20 and data.analog.samples.shape == (0, 3)
    convert(str(source), str(back), ConvertOptions())
    assert read_c3d(back).warnings == []
    _kept_through(source, back)

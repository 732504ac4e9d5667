"""XDF: capd's files read by the reference reader pyxdf, capd reading XDF back (one stream or
several, picked by type or name), and bad files refused with one line."""

from __future__ import annotations

import struct
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import pyxdf

from capd.clock import FakeClock, MonotonicClock
from capd.config import build_config
from capd.errors import FormatError
from capd.formats import xdf
from capd.formats.convert import ConvertOptions, convert, load
from capd.frame import Channel, ChannelKind, Frame, RigLayout
from capd.outputs.take import TakeOutput
from capd.pipeline import Pipeline
from capd.rig import build_rig
from capd.takes.model import FrameBlock, TakeData, TakeHeader
from capd.takes.reader import read_take

CAPD = [sys.executable, "-m", "capd"]
QUIET = {"http": {"enabled": False}, "control": {"enabled": False}, "discovery": {"enabled": False}}
FRAMES = 200


def record_take(folder: Path) -> Path:
    """A real take of a simulated 4-station FASTRAK, at least ``FRAMES`` frames long."""
    config = build_config(
        {
            **QUIET,
            "rig": {"name": "studio"},
            "device": [{"name": "fastrak", "driver": "fastrak", "link": "sim://fastrak?stations=4"}],
            "output": [{"kind": "take", "folder": str(folder), "name": "scene"}],
        },
        "(test)",
    )
    enough = threading.Event()
    with Pipeline(build_rig(config, MonotonicClock())) as pipeline:
        take = pipeline.outputs[0]
        assert isinstance(take, TakeOutput)
        while not enough.wait(0.05):
            if take.status()["frames"] + take.status()["queued"] >= FRAMES:
                enough.set()
    return folder / "scene.take"


@pytest.fixture(scope="module")
def take_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return record_take(tmp_path_factory.mktemp("takes"))


def test_pyxdf_reads_capds_xdf_of_a_recorded_take(take_path: Path, tmp_path: Path) -> None:
    target = tmp_path / "scene.xdf"
    done = subprocess.run(
        [*CAPD, "convert", str(take_path), str(target)], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    take = read_take(take_path)
    streams, header = pyxdf.load_xdf(str(target), synchronize_clocks=False, dejitter_timestamps=False)
    assert header["info"]["version"] == ["1.0"]
    (stream,) = streams
    info = stream["info"]
    assert info["name"] == ["studio"]
    assert info["type"] == ["MoCap"]
    assert info["channel_format"] == ["float32"]
    names = [c.name for c in take.header.layout.channels]
    channels = info["desc"][0]["channels"][0]["channel"]
    labels = [c["label"][0] for c in channels]
    assert labels[:9] == [f"{names[0]}_{s}" for s in ("X", "Y", "Z", "qA", "qB", "qC", "qD", "valid", "filled")]
    assert len(labels) == 9 * len(names)
    assert [c["type"][0] for c in channels[:9]] == [
        "PositionX",
        "PositionY",
        "PositionZ",
        "OrientationA",
        "OrientationB",
        "OrientationC",
        "OrientationD",
        "Confidence",
        "Confidence",
    ]
    assert {c["object"][0] for c in channels} == set(names)
    assert float(info["nominal_srate"][0]) == (take.header.rate_hz or 0.0)
    assert len(stream["time_stamps"]) == take.frame_count >= FRAMES
    np.testing.assert_array_equal(stream["time_stamps"], take.frames.t_host_ns / 1e9)
    footer = stream["footer"]["info"]
    assert int(footer["sample_count"][0]) == take.frame_count
    assert float(footer["first_timestamp"][0]) == take.frames.t_host_ns[0] / 1e9
    assert stream["clock_times"] and set(stream["clock_values"]) == {0.0}
    series = stream["time_series"]
    valid = take.frames.valid
    np.testing.assert_allclose(series[:, 0::9][valid], take.frames.positions[:, :, 0][valid], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(series[:, 3::9][valid], take.frames.rotations[:, :, 3][valid], atol=1e-6)  # A is w
    np.testing.assert_array_equal(series[:, 7::9] > 0.5, valid)
    # With pyxdf's defaults (clock sync on zero offsets, dejitter) the times stay those of the frames.
    synced, _ = pyxdf.load_xdf(str(target), dejitter_timestamps=False)
    np.testing.assert_allclose(synced[0]["time_stamps"], take.frames.t_host_ns / 1e9, atol=1e-9)


def test_an_xdf_comes_back_as_the_same_take_and_goes_on_to_c3d(take_path: Path, tmp_path: Path) -> None:
    target = tmp_path / "scene.xdf"
    convert(str(take_path), str(target), ConvertOptions(), on_terminal=lambda: False)
    original = read_take(take_path)
    again = load(target)
    assert again.header.layout.names == original.header.layout.names
    assert [c.kind for c in again.header.layout.channels] == [c.kind for c in original.header.layout.channels]
    assert again.header.rate_hz == original.header.rate_hz
    np.testing.assert_array_equal(again.frames.t_host_ns, original.frames.t_host_ns)
    np.testing.assert_array_equal(again.frames.valid, original.frames.valid)
    valid = original.frames.valid
    np.testing.assert_allclose(again.frames.positions[valid], original.frames.positions[valid], atol=1e-6)
    np.testing.assert_allclose(again.frames.rotations[valid], original.frames.rotations[valid], atol=1e-6)
    done = subprocess.run(
        [*CAPD, "convert", str(target), str(tmp_path / "scene.c3d")],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    done = subprocess.run(
        [*CAPD, "convert", str(target), str(tmp_path / "back.take")],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert read_take(tmp_path / "back.take").frame_count == original.frame_count


def markers_take(name: str, rate: float, count: int, start_s: float, markers: list[str]) -> TakeData:
    layout = RigLayout(name, [Channel(m, ChannelKind.MARKER, name, i) for i, m in enumerate(markers)])
    clock = FakeClock(start_ns=round(start_s * 1e9))
    frames = []
    for k in range(count):
        frame = Frame.empty(len(markers), k, clock.now_ns())
        frame.valid[:] = True
        frame.positions[:, 0] = k
        frame.positions[:, 1] = np.arange(len(markers))
        frames.append(frame)
        clock.advance(1 / rate)
    return TakeData(TakeHeader(layout, rate, 0, 0), FrameBlock.from_frames(frames))


def eeg_chunks() -> list[bytes]:
    """A one-channel EEG stream with one sample: not motion capture."""
    header = (
        b"<?xml version='1.0'?><info><name>eeg</name><type>EEG</type><channel_count>1</channel_count>"
        b"<nominal_srate>10</nominal_srate><channel_format>float32</channel_format></info>"
    )
    sid = struct.pack("<I", 3)
    return [
        xdf.chunk(xdf.STREAM_HEADER, sid + header),
        xdf.chunk(xdf.SAMPLES, sid + bytes([1, 1, 8]) + struct.pack("<df", 10.0, 1.5)),
    ]


def two_stream_file(path: Path) -> None:
    """A LabRecorder-like file: two MoCap streams (one whose clock is 0.25 s behind the recorder's)
    and an EEG stream."""
    cams = markers_take("cams", 100.0, 100, 10.0, ["A", "B"])
    pens = markers_take("pens", 50.0, 50, 9.75, ["P"])
    body = [
        xdf.file_header(cams),
        *xdf.stream_chunks(cams, 1),
        *xdf.stream_chunks(pens, 2, clock_offset_s=0.25),
        *eeg_chunks(),
    ]
    path.write_bytes(b"".join(body))


def test_the_mocap_streams_are_combined_by_time_with_their_clock_offsets(tmp_path: Path) -> None:
    path = tmp_path / "lab.xdf"
    two_stream_file(path)
    data = xdf.read_xdf(path)
    assert data.header.layout.names == ["A", "B", "P"]
    assert data.frame_count == 100  # the first stream's samples make the frames
    times = data.frames.t_host_ns / 1e9
    assert times[0] == pytest.approx(10.0)
    # pens' sample k was stamped 9.75 + k/50 on its clock, 10.0 + k/50 on the recorder's: frame k of
    # cams (10.0 + k/100) sees pens' sample k // 2.
    np.testing.assert_allclose(data.frames.positions[:, 2, 0], np.arange(100) // 2, atol=1e-6)
    assert data.frames.valid.all()
    np.testing.assert_allclose(data.frames.positions[:, 0, 0], np.arange(100))
    only = xdf.read_xdf(path, "pens")
    assert only.header.layout.names == ["P"]
    assert only.frame_count == 50
    assert only.frames.t_host_ns[0] / 1e9 == pytest.approx(10.0)
    streams, _ = pyxdf.load_xdf(str(path))  # the reference reader agrees on the offset
    pens = next(s for s in streams if s["info"]["name"] == ["pens"])
    assert pens["time_stamps"][0] == pytest.approx(10.0, abs=1e-6)


def test_bad_xdf_files_are_refused_with_one_line(tmp_path: Path) -> None:
    path = tmp_path / "lab.xdf"
    two_stream_file(path)
    with pytest.raises(FormatError, match="no stream called 'nope'"):
        xdf.read_xdf(path, "nope")
    eeg_only = tmp_path / "eeg.xdf"
    eeg_only.write_bytes(b"".join([xdf.file_header(markers_take("x", 1.0, 1, 0.0, ["A"])), *eeg_chunks()]))
    with pytest.raises(FormatError, match="no MoCap stream"):
        xdf.read_xdf(eeg_only)
    truncated = tmp_path / "cut.xdf"
    truncated.write_bytes(path.read_bytes()[:-7])
    with pytest.raises(FormatError, match=r"cut\.xdf"):
        xdf.read_xdf(truncated)
    junk = tmp_path / "junk.xdf"
    junk.write_bytes(b"not an xdf file")
    with pytest.raises(FormatError, match="not an XDF file"):
        xdf.read_xdf(junk)
    done = subprocess.run(
        [*CAPD, "convert", str(junk), str(tmp_path / "out.take")],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "junk.xdf" in done.stderr
    assert not (tmp_path / "out.take").exists()

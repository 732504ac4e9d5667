"""C3D files from other labs and built ones: compared with ezc3d, round-tripped, groups kept, bad ones refused.

Built files (``build``) are laid out byte by byte here, independently of capd's writer, so the
reader is checked on what other software writes: NUL-padded units, units in words, a header scale
that disagrees with POINT:SCALE (or a POINT:SCALE of 0), analog-only files, events, force plates,
DEC and MIPS processors, a parameter section with orphans or with parameters of a type or shape
C3D does not define. Files ezc3d writes are in ``test_c3d_ezc3d.py``.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path

import ezc3d
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capd.cli import main
from capd.errors import FormatError
from capd.formats import c3d_axes
from capd.formats.c3d import OWNED, MarkerData, Rotations, analog_values, read_c3d, write_c3d
from capd.formats.c3d_axes import axis_labels
from capd.formats.c3d_params import CHAR, DEC, FLOAT, INT16, INTEL, MIPS, Parameter, Parameters, ieee_to_processor
from capd.formats.c3d_take import markers_to_take, take_to_markers
from capd.formats.convert import ConvertOptions, convert, load
from capd.frame import Channel, ChannelKind, RigLayout
from capd.takes.model import FrameBlock, TakeData, TakeHeader, TimeMarker, regular_times_ns

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"real takes not found at {DATA}")
SHARED = sorted(DATA.glob("*.c3d")) if DATA.is_dir() else []
EZC3D_READS = [p for p in SHARED if p.name != "sgi_int.c3d"]  # ezc3d refuses MIPS files


def _ezc3d_points(path: Path) -> np.ndarray:
    """ezc3d's points as (T, N, 3) in the file's units, NaN where missing."""
    return np.transpose(ezc3d.c3d(str(path))["data"]["points"][:3], (2, 1, 0))


def _assert_points_match_ezc3d(path: Path) -> None:
    ours = read_c3d(path)
    theirs = _ezc3d_points(path)
    assert theirs.shape == ours.positions.shape
    np.testing.assert_array_equal(~np.isnan(theirs[:, :, 0]), ours.valid)
    np.testing.assert_allclose(ours.positions[ours.valid] / ours.metres_per_unit, theirs[ours.valid], atol=1e-9)


@needs_data
@pytest.mark.parametrize("path", EZC3D_READS, ids=lambda p: p.name)
def test_shared_files_match_ezc3d_point_by_point_and_channel_by_channel(path: Path) -> None:
    ours = read_c3d(path)
    assert ours.warnings == []
    _assert_points_match_ezc3d(path)
    theirs = ezc3d.c3d(str(path))
    assert theirs["parameters"]["POINT"]["LABELS"]["value"][: ours.marker_count] == ours.labels
    analogs = theirs["data"]["analogs"][0].T
    if ours.analog is None:
        assert analogs.size == 0
    else:
        assert ours.analog.labels == theirs["parameters"]["ANALOG"]["LABELS"]["value"][: ours.analog.channel_count]
        np.testing.assert_allclose(analog_values(ours), analogs, rtol=1e-6, atol=1e-9)


@needs_data
def test_mips_integer_file_reads_as_its_intel_float_twin() -> None:
    intel, mips = read_c3d(DATA / "pc_real.c3d"), read_c3d(DATA / "sgi_int.c3d")
    assert intel.analog is not None and mips.analog is not None
    np.testing.assert_array_equal(intel.analog.samples, mips.analog.samples)
    assert [e.label for e in intel.header_events] == [e.label for e in mips.header_events] == [
        "RHS", "STRT", "RMS", "LHS", "RTO", "LMS", "STOP", "LTO", "EOF"
    ]  # fmt: skip
    assert intel.parameters is not None and mips.parameters is not None
    for name in ("FORCE_PLATFORM:CORNERS", "SUBJECT:NAME", "ANALOG:SCALE"):
        a, b = intel.parameters.get(name), mips.parameters.get(name)
        assert a is not None and b is not None and a.data == b.data


def _unowned(parameters: Parameters) -> dict[tuple[str, str], tuple[int, tuple[int, ...], bytes]]:
    kept = {}
    for group in parameters:
        owned = OWNED.get(group.name.upper(), set())
        if group.name.upper() in ("CAPD", "ROTATION"):
            continue
        for key, parameter in group.parameters.items():
            base = key.rstrip("0123456789")
            if key in owned or (base in owned and base in ("LABELS", "DESCRIPTIONS")):
                continue
            kept[(group.name, parameter.name)] = (parameter.type_code, parameter.dimensions, parameter.data)
    return kept


def assert_carried(original: MarkerData, back: MarkerData) -> None:
    """``back`` holds ``original``'s every group capd does not own, its analog samples and its events."""
    assert original.parameters is not None and back.parameters is not None
    assert _unowned(back.parameters) == _unowned(original.parameters)
    assert back.events == original.events
    if original.analog is None:
        assert back.analog is None
    else:
        assert back.analog is not None
        np.testing.assert_array_equal(back.analog.samples, original.analog.samples)


@needs_data
@pytest.mark.parametrize("path", SHARED, ids=lambda p: p.name)
def test_every_group_capd_does_not_own_comes_back_identical_through_a_take(path: Path, tmp_path: Path) -> None:
    take_path, back_path = tmp_path / "x.take", tmp_path / "back.c3d"
    convert(str(path), str(take_path), ConvertOptions())
    convert(str(take_path), str(back_path), ConvertOptions())
    original, back = read_c3d(path), read_c3d(back_path)
    assert_carried(original, back)
    assert back.header_events == original.header_events
    if path.name != "sgi_int.c3d":
        _assert_points_match_ezc3d(back_path)
        ours, theirs = ezc3d.c3d(str(path)), ezc3d.c3d(str(back_path))
        np.testing.assert_allclose(theirs["data"]["analogs"], ours["data"]["analogs"], rtol=1e-6)


@needs_data
def test_fill_keeps_the_gait_trials_38_analog_channels_and_events_checked_with_ezc3d(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source, out = DATA / "PiG_Motion-FlatFoot-Full.c3d", tmp_path / "out.c3d"
    assert main(["fill", str(source), "-o", str(out)]) == 0
    assert "7 gaps found, 7 filled" in capsys.readouterr().out
    before, after = ezc3d.c3d(str(source)), ezc3d.c3d(str(out))
    assert after["data"]["analogs"].shape == before["data"]["analogs"].shape == (1, 38, 3150)
    np.testing.assert_allclose(after["data"]["analogs"], before["data"]["analogs"], rtol=1e-6)
    for name in ("LABELS", "CONTEXTS", "USED"):
        assert after["parameters"]["EVENT"][name]["value"] == before["parameters"]["EVENT"][name]["value"]
    np.testing.assert_array_equal(
        after["parameters"]["EVENT"]["TIMES"]["value"], before["parameters"]["EVENT"]["TIMES"]["value"]
    )
    fp_before, fp_after = before["parameters"]["FORCE_PLATFORM"], after["parameters"]["FORCE_PLATFORM"]
    for name in ("USED", "TYPE", "CORNERS", "ORIGIN", "CHANNEL"):
        np.testing.assert_array_equal(np.asarray(fp_after[name]["value"]), np.asarray(fp_before[name]["value"]))
    points_before, points_after = before["data"]["points"], after["data"]["points"]
    measured = ~np.isnan(points_before)
    np.testing.assert_allclose(points_after[measured], points_before[measured], atol=1e-3)
    assert np.isnan(points_after).sum() < np.isnan(points_before).sum()  # the markers' gaps were filled


# ---------------------------------------------------------------- built files


def build(
    path: Path,
    parameters: Parameters,
    words: np.ndarray,
    *,
    processor: int = INTEL,
    header_scale: float,
    points: int,
    analog_words: int = 0,
    per_frame: int = 0,
    rate: float = 100.0,
    first: int = 1,
) -> None:
    """A C3D file as another program would lay it out: header, parameters, data words (T, W)."""
    order = ">" if processor == MIPS else "<"
    frames = len(words)
    section = parameters.encode(processor)
    data_start = 2 + len(section) // 512
    point = parameters.group("POINT")
    assert point is not None and point.get("DATA_START") is not None
    point.set(Parameter.of_number("DATA_START", INT16, data_start))
    section = parameters.encode(processor)
    header = bytearray(512)
    header[0:2] = bytes([2, 0x50])
    header[2:12] = struct.pack(f"{order}5H", points, analog_words, first, first + frames - 1, 0)
    header[12:16] = ieee_to_processor(np.array([header_scale], dtype=np.float32), processor)
    header[16:20] = struct.pack(f"{order}HH", data_start, per_frame)
    header[20:24] = ieee_to_processor(np.array([rate], dtype=np.float32), processor)
    is_float = header_scale < 0
    data = ieee_to_processor(words, processor) if is_float else np.asarray(words, dtype=f"{order}i2").tobytes()
    path.write_bytes(bytes(header) + section + data + b"\x00" * (-len(data) % 512))


def _parameters(points: int, scale: float, rate: float = 100.0, units: bytes = b"mm", frames: int = 0) -> Parameters:
    parameters = Parameters()
    point = parameters.ensure("POINT", "points")
    point.set(Parameter.of_number("USED", INT16, points))
    point.set(Parameter.of_number("SCALE", FLOAT, scale))
    point.set(Parameter.of_number("RATE", FLOAT, rate))
    point.set(Parameter.of_number("FRAMES", INT16, frames))
    point.set(Parameter.of_number("DATA_START", INT16, 0))
    point.set(Parameter("UNITS", CHAR, (len(units),), units))
    point.set(Parameter.of_strings("LABELS", [f"M{i}" for i in range(points)]))
    return parameters


def _integer_words(frames: int, points: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    words = np.zeros((frames, points, 4))
    words[:, :, :3] = rng.integers(-20000, 20000, size=(frames, points, 3))
    words[:, :, 3] = rng.integers(1, 200, size=(frames, points))
    words[3, 1, 3] = -1  # one missing sample
    return words.reshape(frames, -1)


@pytest.mark.parametrize("units", [b"mm\x00\x00", b"MM  ", b" mm", b"mm\x00 "])
def test_units_padded_with_nul_or_spaces_in_any_case_are_read(tmp_path: Path, units: bytes) -> None:
    path = tmp_path / "units.c3d"
    words = _integer_words(20, 3)
    build(path, _parameters(3, 0.1, units=units, frames=20), words, header_scale=0.1, points=3)
    data = read_c3d(path)
    assert data.metres_per_unit == 1e-3 and data.warnings == []
    expected = words.reshape(20, 3, 4)[:, :, :3] * 0.1 * 1e-3
    np.testing.assert_allclose(data.positions[data.valid], expected[data.valid])
    assert not data.valid[3, 1] and data.valid.sum() == 59


@pytest.mark.parametrize(
    ("units", "metres"),
    [
        (b"millimeter", 1e-3),
        (b"Millimetres ", 1e-3),
        (b"CM\x00", 1e-2),
        (b"centimeters", 1e-2),
        (b"metre", 1.0),
        (b"Meters\x00\x00", 1.0),
        (b"Inches", 0.0254),
        (b"inch", 0.0254),
    ],
)
def test_units_spelled_in_words_either_way_are_read(tmp_path: Path, units: bytes, metres: float) -> None:
    path = tmp_path / "units.c3d"
    build(path, _parameters(3, 0.1, units=units, frames=20), _integer_words(20, 3), header_scale=0.1, points=3)
    data = read_c3d(path)
    assert data.metres_per_unit == metres and data.warnings == []


def test_a_point_scale_of_zero_is_read_with_the_headers_scale_and_a_warning(tmp_path: Path) -> None:
    path = tmp_path / "zero.c3d"
    words = _integer_words(12, 2)
    build(path, _parameters(2, 0.0, frames=12), words, header_scale=0.25, points=2)
    data = read_c3d(path)
    assert data.warnings == ["POINT:SCALE is 0: the header's scale 0.25 was taken"]
    np.testing.assert_allclose(data.positions[data.valid] * 1e3, (words.reshape(12, 2, 4)[:, :, :3] * 0.25)[data.valid])


def test_parameters_no_reader_could_read_back_are_dropped_with_a_warning_and_the_rest_kept(tmp_path: Path) -> None:
    path = tmp_path / "odd.c3d"
    parameters = _parameters(2, 0.1, frames=5)
    odd = parameters.ensure("ODD", "parameters of other writers")
    odd.set(Parameter.of_number("DOUBLE", INT16, 3))
    odd.set(Parameter.of_numbers("DEEP", INT16, [1, 2]))
    odd.set(Parameter.of_number("KEPT", FLOAT, 2.5))
    build(path, parameters, _integer_words(5, 2), header_scale=0.1, points=2)
    raw = bytearray(path.read_bytes())
    double = raw.index(b"DOUBLE") + len(b"DOUBLE") + 2
    raw[double] = 8  # a type no C3D reader knows (an 8-byte float, say)
    deep = raw.index(b"DEEP") + len(b"DEEP") + 2
    raw[deep + 1] = 9  # nine dimensions: C3D allows seven
    path.write_bytes(bytes(raw))
    data = read_c3d(path)
    assert data.warnings == [
        "parameter DOUBLE has the type 8, which C3D does not define: it was dropped, the entries after it kept",
        "parameter DEEP has 9 dimensions (C3D allows 7): it was dropped, the entries after it kept",
    ]
    assert data.parameters is not None
    kept = data.parameters.get("ODD:KEPT")
    assert kept is not None and kept.number() == 2.5
    assert data.parameters.get("ODD:DOUBLE") is None and data.parameters.get("ODD:DEEP") is None


def test_a_header_scale_that_disagrees_with_point_scale_is_read_with_point_scale_and_a_warning(tmp_path: Path) -> None:
    path = tmp_path / "scale.c3d"
    words = _integer_words(30, 4)
    build(path, _parameters(4, 0.2, frames=30), words, header_scale=0.1, points=4)
    data = read_c3d(path)
    assert len(data.warnings) == 1 and "POINT:SCALE taken" in data.warnings[0]
    np.testing.assert_allclose(data.positions[data.valid] * 1e3, (words.reshape(30, 4, 4)[:, :, :3] * 0.2)[data.valid])
    _assert_points_match_ezc3d(path)  # ezc3d takes POINT:SCALE too


def test_a_scale_whose_sign_disagrees_is_read_as_the_data_sections_length_says(tmp_path: Path) -> None:
    path = tmp_path / "sign.c3d"
    words = _integer_words(10, 2).astype(np.float32) * 0.5
    build(path, _parameters(2, 0.5, frames=10), words, header_scale=-0.5, points=2)
    data = read_c3d(path)
    assert "float storage taken" in data.warnings[0]
    np.testing.assert_allclose(data.positions[data.valid] * 1e3, words.reshape(10, 2, 4)[:, :, :3][data.valid])


@pytest.mark.parametrize("processor", [INTEL, DEC, MIPS], ids=["intel", "dec", "mips"])
@pytest.mark.parametrize("storage", ["integer", "float"])
def test_every_processor_and_storage_gives_the_same_values(tmp_path: Path, processor: int, storage: str) -> None:
    path = tmp_path / "p.c3d"
    integer = _integer_words(15, 3, seed=4)
    scale = 0.25 if storage == "integer" else -0.25
    words = integer if storage == "integer" else integer * np.where(np.arange(12) % 4 == 3, 1.0, 0.25)
    parameters = _parameters(3, scale, frames=15)
    parameters.ensure("SUBJECTS", "who").set(Parameter.of_numbers("WEIGHT", FLOAT, [71.5, 1e-3]))
    build(path, parameters, words, processor=processor, header_scale=scale, points=3)
    data = read_c3d(path)
    assert data.warnings == []
    np.testing.assert_allclose(
        data.positions[data.valid] * 1e3, (integer.reshape(15, 3, 4)[:, :, :3] * 0.25)[data.valid]
    )
    residual_steps = integer.reshape(15, 3, 4)[:, :, 3]
    np.testing.assert_allclose(data.residual[data.valid] * 1e3, (residual_steps * 0.25)[data.valid])
    assert data.parameters is not None
    weight = data.parameters.get("SUBJECTS:WEIGHT")
    assert weight is not None
    np.testing.assert_array_equal(weight.numbers(), np.array([71.5, 1e-3], dtype=np.float32))
    if processor != MIPS:
        _assert_points_match_ezc3d(path)


def _analog_only(path: Path, frames: int = 12, channels: int = 3, per_frame: int = 4) -> np.ndarray:
    parameters = _parameters(0, -1.0, frames=frames)
    analog = parameters.ensure("ANALOG", "analog")
    analog.set(Parameter.of_number("USED", INT16, channels))
    analog.set(Parameter.of_number("RATE", FLOAT, 100.0 * per_frame))
    analog.set(Parameter.of_strings("LABELS", [f"EMG{c}" for c in range(channels)]))
    analog.set(Parameter.of_numbers("SCALE", FLOAT, [0.5] * channels))
    analog.set(Parameter.of_numbers("OFFSET", INT16, [2] * channels))
    analog.set(Parameter.of_number("GEN_SCALE", FLOAT, 2.0))
    samples = np.random.default_rng(1).integers(-500, 500, size=(frames * per_frame, channels)).astype(np.float32)
    build(
        path,
        parameters,
        samples.reshape(frames, -1),
        header_scale=-1.0,
        points=0,
        analog_words=channels * per_frame,
        per_frame=per_frame,
    )
    return samples


def test_an_analog_only_file_is_read_round_tripped_and_matches_ezc3d(tmp_path: Path) -> None:
    path, back = tmp_path / "emg.c3d", tmp_path / "back.c3d"
    samples = _analog_only(path)
    data = read_c3d(path)
    assert data.marker_count == 0 and data.frame_count == 12
    assert data.analog is not None
    np.testing.assert_array_equal(data.analog.samples, samples)
    np.testing.assert_allclose(analog_values(data), (samples - 2) * 0.5 * 2.0)
    np.testing.assert_allclose(analog_values(data), ezc3d.c3d(str(path))["data"]["analogs"][0].T)
    convert(str(path), str(back), ConvertOptions())
    again = read_c3d(back)
    assert again.analog is not None
    np.testing.assert_array_equal(again.analog.samples, samples)
    np.testing.assert_allclose(ezc3d.c3d(str(back))["data"]["analogs"][0].T, analog_values(data))


def test_a_file_of_no_points_and_billions_of_frames_is_refused_at_once(tmp_path: Path) -> None:
    path = tmp_path / "hostile.c3d"
    parameters = _parameters(0, -1.0, frames=0xFFFF)  # POINT:FRAMES lies too: nothing to fall back on
    trial = parameters.ensure("TRIAL", "trial")
    trial.set(Parameter("ACTUAL_START_FIELD", INT16, (2,), struct.pack("<HH", 1, 0)))
    trial.set(Parameter("ACTUAL_END_FIELD", INT16, (2,), struct.pack("<HH", 0xFFFF, 0xFFFF)))
    build(path, parameters, np.zeros((1, 0)), header_scale=-1.0, points=0)
    assert path.stat().st_size < 3000
    began = time.perf_counter()
    with pytest.raises(FormatError, match="4294967295 frames but no points and no analog channels"):
        read_c3d(path)
    assert time.perf_counter() - began < 5.0


def test_declared_frames_beyond_the_file_are_refused_before_anything_is_allocated(tmp_path: Path) -> None:
    path = tmp_path / "short.c3d"
    parameters = _parameters(200, -1.0)
    trial = parameters.ensure("TRIAL", "trial")
    trial.set(Parameter("ACTUAL_START_FIELD", INT16, (2,), struct.pack("<HH", 1, 0)))
    trial.set(Parameter("ACTUAL_END_FIELD", INT16, (2,), struct.pack("<HH", 0, 0x4000)))
    build(path, parameters, np.zeros((2, 800)), header_scale=-1.0, points=200)
    with pytest.raises(FormatError, match="truncated: the header promises 1073741824 frames, the file holds 2"):
        read_c3d(path)


def test_parameters_of_an_undeclared_group_are_dropped_with_a_warning(tmp_path: Path) -> None:
    path = tmp_path / "orphan.c3d"
    parameters = _parameters(2, 0.1, frames=5)
    ghost = parameters.ensure("GHOST", "")
    ghost.set(Parameter.of_number("X", INT16, 3))
    build(path, parameters, _integer_words(5, 2), header_scale=0.1, points=2)
    raw = bytearray(path.read_bytes())
    at = raw.index(b"GHOST")
    raw[at - 1] = 0x80 + 100  # the group's number becomes -100: its parameter now has no group
    path.write_bytes(bytes(raw))
    data = read_c3d(path)
    assert data.frame_count == 5
    assert any("belong to no declared group" in w for w in data.warnings)


def test_events_become_time_markers_and_markers_become_an_event_group_ezc3d_reads(tmp_path: Path) -> None:
    path = tmp_path / "events.c3d"
    parameters = _parameters(2, 0.1, frames=50)
    event = parameters.ensure("EVENT", "events")
    event.set(Parameter.of_number("USED", INT16, 2))
    event.set(Parameter.of_strings("LABELS", ["Foot Strike", "Foot Off"]))
    event.set(Parameter.of_strings("CONTEXTS", ["Left", "Right"]))
    event.set(Parameter("TIMES", FLOAT, (2, 2), np.array([0, 0.30, 0, 0.15], dtype=np.float32).tobytes()))
    build(path, parameters, _integer_words(50, 2), header_scale=0.1, points=2, first=11)
    data = read_c3d(path)
    start = 10 / 100.0  # the first frame is 11: times count from it
    assert [m.name for m in data.events] == ["Right Foot Off", "Left Foot Strike"]
    np.testing.assert_allclose([m.time_s for m in data.events], [0.15 - start, 0.30 - start], atol=1e-6)
    take = markers_to_take(data, "events.c3d")
    assert take.header.markers == data.events
    take.header.markers.append(TimeMarker("General Punch", 0.4))
    out = tmp_path / "more.c3d"
    write_c3d(out, take_to_markers(take, 100.0, []))
    theirs = ezc3d.c3d(str(out))["parameters"]["EVENT"]
    assert theirs["LABELS"]["value"] == ["Foot Off", "Foot Strike", "Punch"]
    assert theirs["CONTEXTS"]["value"] == ["Right", "Left", "General"]
    np.testing.assert_allclose(np.asarray(theirs["TIMES"]["value"])[1], [0.15, 0.30, 0.5], atol=1e-6)
    last = read_c3d(out).events[-1]
    assert last.name == "General Punch" and abs(last.time_s - 0.4) < 1e-6


def _sensor_take(frames: int = 40) -> TakeData:
    layout = RigLayout(
        "magnetic", [Channel(n, ChannelKind.SENSOR, "fastrak", i) for i, n in enumerate(("head", "hand"))]
    )
    block = FrameBlock.of_size(frames, 2)
    block.t_host_ns = regular_times_ns(0, frames, 120.0)
    rng = np.random.default_rng(7)
    block.positions = rng.uniform(-1, 1, size=(frames, 2, 3))
    quaternions = rng.normal(size=(frames, 2, 4))
    block.rotations = quaternions / np.linalg.norm(quaternions, axis=2, keepdims=True)
    block.valid[:] = True
    block.valid[5, 1] = False
    return TakeData(TakeHeader(layout, 120.0, 0, 0), block)


def test_sensor_orientations_go_to_a_rotation_group_that_ezc3d_reads(tmp_path: Path) -> None:
    take = _sensor_take()
    path = tmp_path / "sensors.c3d"
    write_c3d(path, take_to_markers(take, 120.0, []))
    theirs = ezc3d.c3d(str(path))
    assert theirs["parameters"]["ROTATION"]["LABELS"]["value"] == ["head", "hand"]
    matrices = theirs["data"]["rotations"]  # 4 x 4 x rotations x frames
    assert matrices.shape == (4, 4, 2, 40)
    valid = take.frames.valid
    expected = Rotation.from_quat(take.frames.rotations[valid]).as_matrix()
    got = np.transpose(matrices, (3, 2, 0, 1))[valid]
    np.testing.assert_allclose(got[:, :3, :3], expected, atol=1e-6)
    np.testing.assert_allclose(got[:, :3, 3], take.frames.positions[valid] * 1e3, atol=1e-3)
    assert np.isnan(np.transpose(matrices, (3, 2, 0, 1))[5, 1]).all()
    back = markers_to_take(read_c3d(path), "sensors.c3d")
    assert [c.kind for c in back.header.layout.channels] == [ChannelKind.SENSOR, ChannelKind.SENSOR]
    same = np.abs(np.sum(back.frames.rotations[valid] * take.frames.rotations[valid], axis=1))
    np.testing.assert_allclose(same, 1.0, atol=1e-6)  # the same orientation (q or -q)


def _many_markers_with_sensors(markers: int, frames: int) -> MarkerData:
    """``markers`` markers and two sensors ("M0" has a point, "tool" has none), one sensor sample missing."""
    rng = np.random.default_rng(11)
    positions = rng.uniform(-1, 1, size=(frames, markers, 3))
    quaternions = rng.normal(size=(frames, 2, 4))
    quaternions /= np.linalg.norm(quaternions, axis=2, keepdims=True)
    valid = np.ones((frames, 2), dtype=bool)
    valid[3, 1] = False
    origins = np.stack([positions[:, 0], rng.uniform(-1, 1, size=(frames, 3))], axis=1)
    rotations = Rotations(["M0", "tool"], origins, quaternions, valid)
    shape = (frames, markers)
    return MarkerData(
        [f"M{i}" for i in range(markers)],
        120.0,
        positions,
        np.ones(shape, dtype=bool),
        np.full(shape, 1e-3),
        np.zeros(shape, dtype=bool),
        rotations=rotations,
    )


def test_orientations_too_far_for_rotation_data_start_become_axis_points_that_ezc3d_reads(tmp_path: Path) -> None:
    # 1000 markers x 1100 frames: 17.6 MB of points, so a ROTATION section would start past
    # block 32,767, where ezc3d (reading DATA_START signed) would silently read other bytes
    data = _many_markers_with_sensors(1000, 1100)
    path = tmp_path / "long.c3d"
    write_c3d(path, data)
    theirs = ezc3d.c3d(str(path))
    assert "ROTATION" not in theirs["parameters"]
    assert theirs["parameters"]["CAPD"]["ORIENTED"]["value"] == ["M0", "tool"]
    labels = [
        label
        for key in ("LABELS", "LABELS2", "LABELS3", "LABELS4")
        for label in theirs["parameters"]["POINT"][key]["value"]
    ]
    assert labels[-7:] == ["tool", "M0_X", "M0_Y", "M0_Z", "tool_X", "tool_Y", "tool_Z"]
    points = np.transpose(theirs["data"]["points"][:3], (2, 1, 0)) / 1e3  # (T, N, 3) metres
    rotations = data.rotations
    assert rotations is not None
    ok = rotations.valid
    for k, name in enumerate(["M0", "tool"]):
        origin = points[:, labels.index(name)]
        np.testing.assert_allclose(origin[ok[:, k]], rotations.positions[ok[:, k], k], atol=1e-6)
        matrices = Rotation.from_quat(rotations.quaternions[ok[:, k], k]).as_matrix()
        for axis, suffix in enumerate("XYZ"):
            along = points[:, labels.index(f"{name}_{suffix}")] - origin
            np.testing.assert_allclose(along[ok[:, k]], matrices[:, :, axis] * 0.1, atol=1e-6)  # 100 mm along it
    assert np.isnan(points[3, labels.index("tool_X")]).all()  # the missing sample is missing
    back = read_c3d(path)
    assert back.warnings == []
    assert back.labels == [*data.labels, "tool"]
    np.testing.assert_allclose(back.positions[:, :1000], data.positions, atol=1e-6)
    assert back.rotations is not None and back.rotations.labels == ["M0", "tool"]
    np.testing.assert_array_equal(back.rotations.valid, ok)
    same = np.abs(np.sum(back.rotations.quaternions[ok] * rotations.quaternions[ok], axis=1))
    np.testing.assert_allclose(same, 1.0, atol=1e-9)  # the same orientation (q or -q)


def test_a_bvh_too_long_for_a_rotation_group_converts_with_axis_points_and_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(c3d_axes, "LAST_ROTATION_BLOCK", 3)  # a few frames are "too long"
    source = tmp_path / "walk.bvh"
    rows = np.random.default_rng(5).uniform(-90, 90, size=(300, 9))
    hierarchy = (
        "HIERARCHY\nROOT hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation "
        "Yrotation\n JOINT spine\n {\n  OFFSET 0 10 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n  End Site\n"
        "  {\n   OFFSET 0 5 0\n  }\n }\n}\nMOTION\n"
    )
    text = "".join(" ".join(f"{v:.4f}" for v in row) + "\n" for row in rows)
    source.write_text(f"{hierarchy}Frames: 300\nFrame Time: 0.0083333\n{text}")
    target = tmp_path / "walk.c3d"
    convert(str(source), str(target), ConvertOptions())
    theirs = ezc3d.c3d(str(target))
    assert "ROTATION" not in theirs["parameters"]
    assert theirs["parameters"]["POINT"]["LABELS"]["value"] == ["hips", "spine", *axis_labels(["hips", "spine"])]
    take = load(source)
    back = markers_to_take(read_c3d(target), "walk.c3d")
    assert [c.kind for c in back.header.layout.channels] == [ChannelKind.SENSOR, ChannelKind.SENSOR]
    np.testing.assert_allclose(back.frames.positions, take.frames.positions, atol=1e-6)
    same = np.abs(np.sum(back.frames.rotations * take.frames.rotations, axis=2))
    np.testing.assert_allclose(same, 1.0, atol=1e-9)
    # written again where a ROTATION group fits: the axis points and CAPD:ORIENTED are gone
    monkeypatch.setattr(c3d_axes, "LAST_ROTATION_BLOCK", 32767)
    again = tmp_path / "again.c3d"
    write_c3d(again, take_to_markers(back, 120.0, []))
    theirs = ezc3d.c3d(str(again))
    assert theirs["parameters"]["POINT"]["LABELS"]["value"] == ["hips", "spine"]
    assert theirs["parameters"]["ROTATION"]["LABELS"]["value"] == ["hips", "spine"]
    assert "ORIENTED" not in theirs["parameters"]["CAPD"]

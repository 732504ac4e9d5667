"""Streamed conversion gives what a conversion in memory gives, at every chunk boundary; and the
fast number text is the bytes Python's ``%`` formatting prints."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest

from capd.cli import main
from capd.errors import FormatError
from capd.formats import bvh, convert
from capd.formats.bvh import BvhStream, bvh_to_take, format_bvh, parse_bvh, read_bvh, take_to_bvh
from capd.formats.c3d import MarkerData, read_c3d, write_c3d
from capd.formats.convert import ConvertOptions
from capd.formats.numbers import first_bad_number, fixed_point_rows, whitespace_floats
from capd.progress import ProgressBar
from capd.takes.reader import read_take

HIERARCHY = """HIERARCHY
ROOT hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT spine
\t{
\t\tOFFSET 0 10.5 0
\t\tCHANNELS 3 Xrotation Yrotation Zrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 5 0
\t\t}
\t}
}
MOTION
"""


def motion_bvh(frames: int, seed: int = 0) -> str:
    values = np.random.default_rng(seed).uniform(-170, 170, size=(frames, 9)).round(4)
    rows = "".join(" ".join(f"{v:.4f}" for v in row) + "\n" for row in values)
    return f"{HIERARCHY}Frames: {frames}\nFrame Time: 0.0083333\n{rows}"


def percent_rows(table: np.ndarray, cells: list[str], separator: str) -> str:
    """The text Python's own ``%`` formatting gives, cell by cell (NaN left empty)."""
    lines = []
    for row in table.tolist():
        lines.append(separator.join("" if math.isnan(v) else cell % v for v, cell in zip(row, cells, strict=True)))
    return "".join(line + "\n" for line in lines)


def short_form(value: float) -> str:
    """BVH's six decimals without trailing zeros, as capd wrote them one value at a time."""
    text = f"{value:.6f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def hard_values(rows: int, seed: int = 1) -> np.ndarray:
    """Values where rounding to six decimals is hardest: halves of the last digit, negative
    zeros, tiny and large values, integers."""
    rng = np.random.default_rng(seed)
    columns = 8
    parts = [
        rng.normal(size=(rows, columns)) * 10.0 ** rng.integers(-9, 10, size=(rows, columns)),
        (rng.integers(-(10**7), 10**7, size=(rows, columns)) + 0.5) / 1e6,
        rng.integers(-(10**6), 10**6, size=(rows, columns)) / 1e6,
        rng.normal(size=(rows, columns)).round(3),
    ]
    table = np.concatenate(parts)
    table[rng.random(table.shape) < 0.03] = -0.0
    table[rng.random(table.shape) < 0.03] = 1e300
    return table


def test_fixed_point_text_is_what_percent_formatting_prints() -> None:
    table = hard_values(500)
    table[::7, 3] = np.nan
    cells = ["%.6f"] * table.shape[1]
    assert fixed_point_rows(table, 6, ",", blank_nan=True).decode() == percent_rows(table, cells, ",")
    integers = np.random.default_rng(2).integers(-(10**12), 10**12, size=(300, 3)).astype(np.float64)
    mixed = np.concatenate([integers[:, :1], table[:300, :2], integers[:, 1:]], axis=1)
    expected = percent_rows(mixed, ["%d", "%.6f", "%.6f", "%d", "%d"], ",")
    assert fixed_point_rows(mixed, [0, 6, 6, 0, 0], ",").decode() == expected


def test_fixed_point_short_form_is_what_bvh_wrote_value_by_value() -> None:
    table = hard_values(500, seed=3)
    expected = "".join(" ".join(short_form(v) for v in row) + "\n" for row in table.tolist())
    assert fixed_point_rows(table, 6, " ", trim=True).decode() == expected
    assert fixed_point_rows(np.zeros((0, 4)), 6) == b""
    assert fixed_point_rows(np.zeros((3, 0)), 6) == b"\n\n\n"


@pytest.mark.parametrize("frames", [0, 1, 7, 100, 101])
def test_a_bvh_read_in_pieces_is_the_bvh_read_whole(frames: int, monkeypatch: pytest.MonkeyPatch) -> None:
    text = motion_bvh(frames)
    whole = parse_bvh(text)
    monkeypatch.setattr(bvh, "_HEAD_BYTES", 16)  # the hierarchy arrives in pieces that cut words
    monkeypatch.setattr(bvh, "_MOTION_BYTES", 37)  # and so does the motion
    data = text.encode()
    with BvhStream(io.BytesIO(data), len(data), "<pieces>") as stream:
        parts = list(stream.chunks(frames_per_chunk=6))
    assert all(0 < len(part) <= 6 for part in parts)
    joined = np.concatenate(parts) if parts else np.zeros((0, 9))
    assert np.array_equal(joined, whole.values)
    assert len(whole.values) == frames


def test_a_bvh_padded_or_cut_short_in_a_later_piece_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(bvh, "_MOTION_BYTES", 64)
    text = motion_bvh(30)
    with pytest.raises(
        Exception, match="truncated or padded: the header says 30 frames of 9 values, the file holds 31"
    ):
        parse_bvh(text + " ".join(["1"] * 9) + "\n", "padded.bvh")
    with pytest.raises(FormatError, match="the file holds 29"):
        parse_bvh(text[: text.rindex("\n", 0, len(text) - 1) + 1], "cut.bvh")
    with pytest.raises(FormatError, match="a motion value is 'x', not a finite number"):
        parse_bvh(text[:-1] + " x\n", "bad.bvh")


@pytest.mark.parametrize("frames", [0, 1, 4097, 5000])
def test_bvh_to_take_to_bvh_streamed_is_exact_at_chunk_boundaries(tmp_path: Path, frames: int) -> None:
    source = tmp_path / "in.bvh"
    source.write_text(motion_bvh(frames))
    options = ConvertOptions()
    convert.convert(str(source), str(tmp_path / "streamed.take"), options)
    streamed = read_take(tmp_path / "streamed.take")
    whole = bvh_to_take(read_bvh(source), "in.bvh")
    assert len(streamed.frames) == frames
    assert np.array_equal(streamed.frames.positions, whole.frames.positions)
    assert np.array_equal(streamed.frames.t_host_ns, whole.frames.t_host_ns)
    assert np.array_equal(streamed.frames.seq, whole.frames.seq)
    if frames:
        assert streamed.frames.joints is not None and whole.frames.joints is not None
        assert np.array_equal(streamed.frames.joints.local_rotations, whole.frames.joints.local_rotations)
    convert.convert(str(tmp_path / "streamed.take"), str(tmp_path / "back.bvh"), options)
    convert.convert(str(source), str(tmp_path / "direct.bvh"), options)
    again = read_bvh(tmp_path / "back.bvh")
    assert np.array_equal(again.values, read_bvh(source).values)  # the round trip changes no digit
    assert (tmp_path / "direct.bvh").read_bytes() == (tmp_path / "back.bvh").read_bytes()
    if frames:
        assert (tmp_path / "back.bvh").read_text() == format_bvh(take_to_bvh(whole, "x"))


def test_take_to_csv_streamed_is_the_percent_text(tmp_path: Path) -> None:
    frames = 1000  # four take chunks of 256, 256, 256 and 232 frames
    rng = np.random.default_rng(4)
    positions = rng.normal(size=(frames, 3, 3))
    valid = rng.random((frames, 3)) > 0.1
    labels = ["A", "B, with a comma", "C"]
    marker_data = MarkerData(labels, 120.0, positions * valid[..., None], valid, np.full((frames, 3), 1e-4), ~valid)
    write_c3d(tmp_path / "in.c3d", marker_data)
    convert.convert(str(tmp_path / "in.c3d"), str(tmp_path / "in.take"), ConvertOptions())
    convert.convert(str(tmp_path / "in.take"), str(tmp_path / "out.csv"), ConvertOptions())
    take = read_take(tmp_path / "in.take")
    lines = (tmp_path / "out.csv").read_text().splitlines()
    assert lines[0].startswith("frame [number],time [s],A x [m]") and '"B, with a comma x [m]"' in lines[0]
    block = take.frames
    table = [block.seq[:, None].astype(float), ((block.t_host_ns - block.t_host_ns[0]) / 1e9)[:, None]]
    for index in range(3):
        sample = np.concatenate([block.positions[:, index], block.residual[:, index, None]], axis=1)
        table.append(np.where(block.valid[:, index, None], sample, np.nan))
        table.append(block.filled[:, index, None].astype(float))
    cells = ["%d", "%.6f"] + (["%.6f"] * 4 + ["%d"]) * 3  # per marker: x, y, z, residual, filled
    expected = percent_rows(np.concatenate(table, axis=1), cells, ",")
    assert "\n".join(lines[1:]) + "\n" == expected
    assert len(lines) == frames + 1


def test_zero_frames_and_one_frame_go_to_csv(tmp_path: Path) -> None:
    for frames in (0, 1):
        source = tmp_path / f"in{frames}.bvh"
        source.write_text(motion_bvh(frames))
        convert.convert(str(source), str(tmp_path / f"out{frames}.csv"), ConvertOptions())
        assert len((tmp_path / f"out{frames}.csv").read_text().splitlines()) == 1 + frames


def test_a_long_conversion_draws_a_progress_bar_on_a_terminal(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    shown = io.StringIO()

    class OnATerminal(ProgressBar):
        def __init__(self, label: str, *, enabled: bool | None = None) -> None:
            super().__init__(label, enabled=enabled, stream=shown, delay_s=0.0)

    monkeypatch.setattr(convert, "ProgressBar", OnATerminal)
    source = tmp_path / "in.bvh"
    source.write_text(motion_bvh(9000))
    convert.convert(str(source), str(tmp_path / "out.take"), ConvertOptions(), on_terminal=lambda: True)
    assert "converting in.bvh [" in shown.getvalue() and shown.getvalue().endswith("9000/9000\n")
    quiet = io.StringIO()
    monkeypatch.setattr(shown, "write", quiet.write)
    convert.convert(str(source), str(tmp_path / "out2.take"), ConvertOptions(), on_terminal=lambda: False)
    assert quiet.getvalue() == ""


def test_a_c3d_parameter_name_with_control_bytes_is_shown_on_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    frames = 10
    marker_data = MarkerData(
        ["A"],
        100.0,
        np.zeros((frames, 1, 3)),
        np.ones((frames, 1), bool),
        np.zeros((frames, 1)),
        np.zeros((frames, 1), bool),
    )
    good = tmp_path / "good.c3d"
    write_c3d(good, marker_data)
    data = bytearray(good.read_bytes())
    at = data.index(b"UNITS", 512)
    data[at : at + 5] = b"U\nI\x1bS"
    data[at + 7] = 7  # a type code C3D does not have: the parameter is dropped, the file read on
    odd = tmp_path / "odd.c3d"
    odd.write_bytes(bytes(data))
    assert main(["fill", str(odd), "-o", str(tmp_path / "out.c3d")]) == 0
    assert main(["convert", str(odd), str(tmp_path / "out.take")]) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 2
    for line in warnings:
        assert line == (
            f"warning: {odd}: parameter U\\x0aI\\x1bS has the type 7, which C3D does not define: "
            "it was dropped, the entries after it kept"
        )
    filled = read_c3d(tmp_path / "out.c3d")
    assert filled.parameters is not None and filled.parameters.get("POINT:RATE") is not None  # read on past it


@pytest.mark.parametrize("mode", ["offline", "live"])
def test_fill_draws_progress_bars_on_a_terminal(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, mode: str) -> None:
    shown = io.StringIO()

    class OnATerminal(ProgressBar):
        def __init__(self, label: str) -> None:
            super().__init__(label, enabled=True, stream=shown, delay_s=0.0)

    monkeypatch.setattr("capd.commands.fill.ProgressBar", OnATerminal)
    frames = 600
    t = np.arange(frames)[:, None] / 100.0
    body = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]])
    positions = body[None] + np.concatenate([np.sin(t), np.cos(t), 0.1 * t], axis=1)[:, None, :]
    valid = np.ones((frames, 4), dtype=bool)
    valid[300:320, 1] = False
    labels = ["A", "B", "C", "D"]
    write_c3d(tmp_path / "in.c3d", MarkerData(labels, 100.0, positions, valid, np.zeros((frames, 4)), ~valid & False))
    assert main(["fill", str(tmp_path / "in.c3d"), "-o", str(tmp_path / "out.c3d"), "--mode", mode]) == 0
    text = shown.getvalue()
    for bar in ("reading in.c3d [", "filling in.c3d [", "writing out.c3d ["):
        assert bar in text
    assert text.count("\n") >= 3


def test_motion_numbers_read_as_float_reads_them_and_nothing_strict_float_refuses() -> None:
    rng = np.random.default_rng(4)
    values = rng.normal(size=3000) * 10.0 ** rng.integers(-30, 30, size=3000)
    words = [repr(float(v)) for v in values] + [f"{v:.4f}" for v in rng.uniform(-180, 180, 3000)]
    words += [f"{v:.17e}" for v in values[:200]] + [f"{v:.25f}" for v in values[:200]]  # beyond 18 digits
    words += ["0", "-0", "+5", "5.", ".5", "-.5e3", "1E5", "00012.5000", "1e-400", "123456789012345678901234"]
    read = whitespace_floats(" \n\t".join(words))
    assert read is not None
    expected = np.array([float(w) for w in words])
    np.testing.assert_array_equal(read.view(np.int64), expected.view(np.int64))  # bit for bit, -0.0 too
    for bad in ["1e", ".", "-", "1.2.3", "0x10", "inf", "nan", "1_0", "1e400", "+-1", "e5", "1,5", "\x1c"]:
        assert whitespace_floats(f"1 2 {bad} 3") is None, bad
        assert first_bad_number(["1", bad]) == bad  # the word the refusal names
    blank = whitespace_floats(" \n ")
    assert blank is not None and blank.size == 0

"""``capd convert`` on the command line: bad input files, existing outputs, CSV header, progress."""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from capd.cli import OUTPUT_CLOSED_STATUS, main
from capd.commands import convert as convert_command
from capd.formats.bvh import parse_bvh
from capd.progress import ProgressBar
from capd.takes.reader import read_take

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"real takes not found at {DATA}")


def one_error_line(capsys: pytest.CaptureFixture[str], path: Path) -> str:
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert str(path) in lines[0]
    return lines[0]


def _truncated(source: Path, target: Path, fraction: float) -> Path:
    content = source.read_bytes()
    target.write_bytes(content[: int(len(content) * fraction)])
    return target


@needs_data
@pytest.mark.parametrize(
    ("name", "make"),
    [
        ("cut.c3d", lambda d, t: _truncated(d / "c3d" / "pc_real.c3d", t, 0.6)),
        ("tiny.c3d", lambda d, t: _truncated(d / "c3d" / "pc_real.c3d", t, 0.05)),
        ("cut.bvh", lambda d, t: _truncated(d / "bvh" / "bandai_walk_normal_002.bvh", t, 0.7)),
        ("hierarchy-only.bvh", lambda d, t: _truncated(d / "bvh" / "bandai_walk_normal_002.bvh", t, 0.1)),
        ("cut.amc", lambda d, t: _truncated(d / "bvh" / "cmu_11_01.amc", t, 0.5)),
    ],
)
def test_truncated_files_are_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, make: object
) -> None:
    source = make(DATA, tmp_path / name)  # type: ignore[operator]
    if name.endswith(".amc"):
        (tmp_path / "cut.asf").write_bytes((DATA / "bvh" / "cmu_11.asf").read_bytes())
    out = tmp_path / "out.take"
    assert main(["convert", str(source), str(out)]) == 2
    one_error_line(capsys, source)
    assert not out.exists()


@pytest.mark.parametrize("suffix", [".c3d", ".bvh", ".amc", ".take"])
def test_garbage_files_are_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], suffix: str) -> None:
    source = tmp_path / f"garbage{suffix}"
    source.write_bytes(bytes(range(256)) * 20)
    (tmp_path / "garbage.asf").write_text(":root\n:bonedata\n:hierarchy\n")
    assert main(["convert", str(source), str(tmp_path / "out.csv")]) == 2
    one_error_line(capsys, source)


def test_unknown_suffix_and_bad_order_are_usage_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    source = tmp_path / "x.txt"
    source.write_text("hello")
    assert main(["convert", str(source), str(tmp_path / "y.take")]) == 2
    assert "unknown file type" in capsys.readouterr().err
    assert main(["convert", str(tmp_path / "a.bvh"), str(tmp_path / "b.bvh"), "--order", "XXY"]) == 2
    assert "--order" in capsys.readouterr().err


@needs_data
def test_existing_output_is_refused_unless_forced(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    source = DATA / "bvh" / "fairmotion_sinusoidal.bvh"
    target = tmp_path / "out.bvh"
    target.write_text("precious")
    assert main(["convert", str(source), str(target)]) == 2
    assert "exists already" in one_error_line(capsys, target)
    assert target.read_text() == "precious"
    assert main(["convert", str(source), str(target), "--force"]) == 0
    assert len(parse_bvh(target.read_text()).values) == 120
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".part")]


@needs_data
def test_csv_names_every_column_with_its_unit_and_leaves_gaps_empty(tmp_path: Path) -> None:
    source = DATA / "c3d" / "pc_real.c3d"
    target = tmp_path / "out.csv"
    assert main(["convert", str(source), str(target)]) == 0
    lines = target.read_text().splitlines()
    header = lines[0].split(",")
    assert header[:2] == ["frame [number]", "time [s]"]
    assert header[2:7] == ["RFT1 x [m]", "RFT1 y [m]", "RFT1 z [m]", "RFT1 residual [m]", "RFT1 filled [0/1]"]
    assert all("[" in column for column in header)
    assert len(lines) == 1 + 89
    rows = [line.split(",") for line in lines[1:]]
    assert all(len(row) == len(header) for row in rows)
    assert any(row[2] == "" for row in rows)  # the take has gaps
    assert float(rows[1][1]) == pytest.approx(0.02)


@needs_data
def test_bvh_through_the_cli_keeps_the_source_units_and_axes(tmp_path: Path) -> None:
    source = DATA / "bvh" / "bandai_walk_normal_002.bvh"
    assert main(["convert", str(source), str(tmp_path / "walk.take")]) == 0
    take = read_take(tmp_path / "walk.take")
    assert take.header.source["length_unit"] == "cm"
    assert take.header.source["up"] == "y"
    hips = take.header.layout.names.index("Hips")
    assert 0.8 < float(np.median(take.frames.positions[:, hips, 2])) < 1.1  # hip height, metres, Z up


def test_a_long_conversion_shows_progress_on_a_terminal_only(tmp_path: Path) -> None:
    now = [0.0]
    shown, quiet = io.StringIO(), io.StringIO()
    loud = ProgressBar("converting x", enabled=True, stream=shown, clock=lambda: now[0])
    off = ProgressBar("converting x", stream=quiet, clock=lambda: now[0])  # StringIO is no terminal
    for done in range(0, 100_001, 25_000):
        now[0] += 0.6
        loud(done, 100_000)
        off(done, 100_000)
    loud.finish()
    assert "converting x" in shown.getvalue()
    assert shown.getvalue().rstrip("\n").endswith("100000/100000")
    assert quiet.getvalue() == ""


@needs_data
def test_an_output_folder_that_does_not_exist_is_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "missing" / "out.take"
    assert main(["convert", str(DATA / "bvh" / "fairmotion_sinusoidal.bvh"), str(target)]) == 2
    assert "cannot write" in one_error_line(capsys, target)


def test_output_into_a_closed_pipe_ends_quietly_with_141() -> None:
    """``capd ... | head``: the reader has gone before capd's output is flushed at the end."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        done = subprocess.run(
            [sys.executable, "-m", "capd", "devices", "--udev-rules"],
            stdout=write_end,
            stderr=subprocess.PIPE,
            timeout=120,
            check=False,
        )
    finally:
        os.close(write_end)
    assert done.returncode == OUTPUT_CLOSED_STATUS == 141
    assert done.stderr == b""


def test_a_closed_pipe_met_while_a_command_prints_ends_it_quietly(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The reader goes while the command still prints (every line written through at once)."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    closed = io.TextIOWrapper(os.fdopen(write_end, "wb", buffering=0), write_through=True)
    monkeypatch.setattr(sys, "stdout", closed)
    try:
        assert main(["devices", "--udev-rules"]) == OUTPUT_CLOSED_STATUS
        closed.write("after the end\n")  # standard output now leads nowhere, without an error
        closed.flush()
    finally:
        monkeypatch.undo()
        closed.close()
    assert capsys.readouterr().err == ""


def test_a_broken_pipe_to_anything_but_standard_output_is_still_a_failure(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A helper program capd feeds going away is a failure to report, not a reader that had enough."""

    def helper_went_away(args: object) -> int:
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(convert_command, "run", helper_went_away)
    assert main(["convert", str(tmp_path / "a.take"), str(tmp_path / "b.csv")]) == 1
    assert "unexpected BrokenPipeError" in capsys.readouterr().err

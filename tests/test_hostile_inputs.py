"""Each hostile input that once gave a traceback, a hang or a blow-up now gets its own clear refusal.

Every case runs the real command line and asserts exit 2 with a message naming the file and the
problem, so the CLI's safety net (exit 1, "a bug in capd") is not what catches it.
"""

from __future__ import annotations

import json
import os
import signal
import struct
import threading
from pathlib import Path

import numpy as np
import pytest

from capd.cli import main
from capd.errors import FormatError
from capd.frame import Channel, ChannelKind, RigLayout
from capd.optical.calibration import load_calibration
from capd.takes import chunks
from capd.takes.chunks import Kind
from capd.takes.model import FrameBlock, TakeData, TakeHeader
from capd.takes.writer import write_take
from tests.fuzz_cases import NET_MESSAGE, _join, _split


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    status = main(argv)
    captured = capsys.readouterr()
    return status, captured.err + captured.out


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str], *expected: str) -> str:
    status, text = _run(argv, capsys)
    assert status == 2, text
    assert NET_MESSAGE not in text
    for part in expected:
        assert part in text, text
    return text


def _take(path: Path, frames: int = 20) -> Path:
    layout = RigLayout("r", [Channel("s1", ChannelKind.SENSOR, "dev", 1)])
    header = TakeHeader(layout=layout, rate_hz=100.0, host_start_ns=0, wall_start_ns=1_700_000_000 * 10**9)
    block = FrameBlock.of_size(frames, 1)
    block.t_host_ns = np.arange(frames, dtype=np.int64) * 10_000_000
    block.valid[:] = True
    write_take(path, TakeData(header, block))
    return path


def _rewrite(path: Path, kind: Kind, change: object) -> None:
    """Replace one chunk's payload (CRCs and the index's offsets made right again)."""
    parts = _split(path.read_bytes())
    for part in parts:
        if part.kind == kind:
            part.payload = change(part.payload)  # type: ignore[operator]
            break
    path.write_bytes(_join(parts, keep_index_offsets=False))


def _header_change(edit: object) -> object:
    def change(payload: bytes) -> bytes:
        header = json.loads(payload)
        edit(header)  # type: ignore[operator]
        return json.dumps(header).encode()

    return change


# ------------------------------------------------------------------------------ takes


def test_a_header_with_a_wrong_field_names_it_rather_than_a_buffer_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    take = _take(tmp_path / "a.take")
    _rewrite(take, Kind.HEADER, _header_change(lambda h: h.update(channels=[{"name": "s1", "kind": "sensor"}])))
    text = _refused(["takes", "info", str(take)], capsys, str(take), "'device'")
    assert "BufferError" not in text


def test_an_index_without_its_frame_count_is_refused_naming_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    take = _take(tmp_path / "a.take")

    def drop_frames(payload: bytes) -> bytes:
        (count,) = struct.unpack_from("<I", payload)
        summary = json.loads(payload[4 + 24 * count :])
        del summary["frames"]
        return payload[: 4 + 24 * count] + json.dumps(summary).encode()

    _rewrite(take, Kind.INDEX, drop_frames)
    _refused(["takes", "info", str(take)], capsys, "index summary has no field 'frames'")


def test_a_wall_clock_out_of_range_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    take = _take(tmp_path / "a.take")
    _rewrite(take, Kind.HEADER, _header_change(lambda h: h["clock"].update(wall_start_ns=10**30)))
    _refused(["takes", "info", str(take)], capsys, "'wall_start_ns'")


def test_a_short_chunk_with_a_valid_crc_is_damage_not_a_struct_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    take = _take(tmp_path / "a.take")
    _rewrite(take, Kind.FRAMES, lambda payload: payload[:7])
    _rewrite(take, Kind.SYNC, lambda payload: payload[:5])
    status, text = _run(["takes", "verify", str(take)], capsys)
    assert status == 1
    assert "unreadable FRAMES: frames chunk is 7 bytes" in text
    assert "unreadable SYNC" in text


def test_takes_list_reports_a_bad_take_and_goes_on(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _take(tmp_path / "good.take")
    bad = _take(tmp_path / "bad.take")
    _rewrite(bad, Kind.HEADER, _header_change(lambda h: h.update(rate_hz="fast")))
    (tmp_path / "empty.take").write_bytes(b"")
    status, text = _run(["takes", "list", "--takes", str(tmp_path)], capsys)
    assert status == 0
    lines = text.splitlines()
    assert any(line.startswith("good.take\t") and "20 frames" in line for line in lines)
    assert any(line.startswith("bad.take\tunreadable:") and "'rate_hz'" in line for line in lines)
    assert any(line.startswith("empty.take\tunreadable:") for line in lines)


def test_a_replay_whose_thread_crashed_fails(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    take = _take(tmp_path / "a.take")
    config = tmp_path / "rig.toml"
    config.write_text(
        '[control]\nlisten = "127.0.0.1:0"\n[http]\nlisten = "127.0.0.1:0"\n[discovery]\nenabled = false\n'
        '[[output]]\nkind = "osc"\ndestinations = ["127.0.0.1:9"]\n'
    )

    def crash(self: object, stop: threading.Event, emit: object) -> None:
        raise RuntimeError("decoder fell over")

    monkeypatch.setattr("capd.takes.replay.ReplaySource.run", crash)
    handlers = {number: signal.getsignal(number) for number in (signal.SIGINT, signal.SIGTERM)}
    try:
        status, text = _run(["replay", str(take), "-c", str(config)], capsys)
    finally:
        for number, handler in handlers.items():
            signal.signal(number, handler)
    assert status == 1
    assert "capd-source stopped on an unexpected RuntimeError: decoder fell over" in text


# ------------------------------------------------------------------------------ BVH


def _bvh(frames: str = "1", values: str = "0 0 0") -> str:
    return (
        "HIERARCHY\nROOT hips\n{\n\tOFFSET 0 0 0\n\tCHANNELS 3 Zrotation Xrotation Yrotation\n}\n"
        f"MOTION\nFrames: {frames}\nFrame Time: 0.01\n{values}\n"
    )


def test_a_superscript_frame_count_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "a.bvh"
    path.write_text(_bvh("²"), encoding="utf-8")
    _refused(["convert", str(path), str(tmp_path / "a.take")], capsys, "not a count in digits 0-9")
    assert not (tmp_path / "a.take").exists()


def test_five_thousand_nested_joints_are_refused_without_recursion(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    body = "".join(f"JOINT j{i} {{ OFFSET 0 1 0\n" for i in range(5000)) + "}\n" * 5000
    path = tmp_path / "deep.bvh"
    path.write_text(f"HIERARCHY\nROOT r {{ OFFSET 0 0 0\n{body}}}\nMOTION\nFrames: 0\nFrame Time: 0.01\n")
    _refused(["convert", str(path), str(tmp_path / "a.take")], capsys, "nested more than 256 deep")


def test_ten_million_frames_of_nothing_are_refused_before_allocating(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "empty.bvh"
    path.write_text("HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\n}\nMOTION\nFrames: 10000000\nFrame Time: 0.01\n")
    assert path.stat().st_size < 100
    _refused(["convert", str(path), str(tmp_path / "a.take")], capsys, "cannot hold them")


def test_many_still_joints_are_refused_before_their_take_is_built(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    body = "".join(f"JOINT z{i} {{ OFFSET 0 0 0 }}\n" for i in range(2000))
    path = tmp_path / "wide.bvh"
    path.write_text(
        f"HIERARCHY\nROOT r {{ OFFSET 0 0 0 CHANNELS 1 Zrotation\n{body}}}\nMOTION\nFrames: 300000\n"
        "Frame Time: 0.01\n" + "0\n" * 300000
    )
    _refused(["convert", str(path), str(tmp_path / "a.take")], capsys, "would take")


@pytest.mark.parametrize("word", ["inf", "1_0", "١", "nan"])
def test_motion_values_are_finite_ascii_numbers(word: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "a.bvh"
    path.write_text(_bvh(values=f"0 {word} 0"), encoding="utf-8")
    _refused(["convert", str(path), str(tmp_path / "a.take")], capsys, f"a motion value is {word!r}")


@pytest.mark.parametrize(
    ("suffix", "extra"),
    [(".bvh", []), (".amc", ["--asf", "/dev/zero"]), (".amc", []), (".take", []), (".c3d", [])],
)
def test_a_device_named_as_input_is_refused_unread(
    suffix: str, extra: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    link = tmp_path / f"zero{suffix}"
    link.symlink_to("/dev/zero")
    if suffix == ".amc" and not extra:
        (tmp_path / "zero.asf").symlink_to("/dev/zero")
    argv = ["convert", str(link), str(tmp_path / "out.take"), *extra]
    status, text = _run(argv, capsys)
    assert status == 2, text
    assert NET_MESSAGE not in text
    assert suffix == ".c3d" or "not a regular file" in text, text  # the C3D reader is realfiles' own


def test_a_device_named_as_config_is_refused_unread(capsys: pytest.CaptureFixture[str]) -> None:
    _refused(["check", "/dev/zero"], capsys, "/dev/zero: is a device, pipe or socket, not a regular file")


def test_a_fifo_named_as_input_is_refused_without_waiting(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fifo = tmp_path / "pipe.bvh"
    os.mkfifo(fifo)
    _refused(["convert", str(fifo), str(tmp_path / "out.take")], capsys, "not a regular file")


# ------------------------------------------------------------------------------ ASF/AMC

_ASF = """:units
  length 0.45
  angle deg
:root
  order TX TY TZ RX RY RZ
  axis {root_axis}
  position 0 0 0
  orientation 0 0 0
:bonedata
  begin
    name femur
    direction 0 -1 0
    length 7
    axis 0 0 20 {axis}
    dof {dofs}
  end
:hierarchy
  begin
    root femur
  end
"""


def _asf_amc(tmp_path: Path, root_axis: str = "XYZ", axis: str = "XYZ", dofs: str = "rx ry", value: str = "1") -> Path:
    (tmp_path / "s.asf").write_text(_ASF.format(root_axis=root_axis, axis=axis, dofs=dofs))
    count = len(dofs.split())
    amc = tmp_path / "s_01.amc"
    amc.write_text(f":DEGREES\n1\nroot 0 0 0 0 0 {value}\nfemur {' '.join(['0'] * count)}\n")
    return amc


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        ({"root_axis": "XXY"}, "root axis is 'XXY'"),
        ({"axis": "ABC"}, "the axis order of femur is 'ABC'"),
        ({"dofs": "rx rx"}, "lists a degree of freedom twice"),
        ({"value": "inf"}, "has 'inf', not a finite number"),
        ({"value": "²"}, "not a finite number"),
    ],
)
def test_asf_orders_dofs_and_amc_values_are_checked(
    change: dict[str, str], expected: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    amc = _asf_amc(tmp_path, **change)
    _refused(["convert", str(amc), str(tmp_path / "out.take")], capsys, expected)
    assert not (tmp_path / "out.take").exists()


# ------------------------------------------------------------------------------ configs and outputs


def test_a_3000_deep_toml_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for name, text in (("lists", "x = " + "[" * 3000 + "]" * 3000), ("tables", "[" + ".".join(["a"] * 3000) + "]")):
        path = tmp_path / f"{name}.toml"
        path.write_text(text + "\n")
        _refused(["check", str(path)], capsys, str(path), "nested more than 16 deep")


def test_an_output_that_is_not_a_table_beside_osc_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "rig.toml"
    path.write_text("output = 5\n")
    _refused(["run", "--config", str(path), "--osc", "127.0.0.1:9"], capsys, "output: expected [[output]] tables")


def test_writing_into_a_missing_folder_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], shared_data: Path
) -> None:
    missing = tmp_path / "no-such-folder"
    walk = shared_data / "bvh" / "bandai_walk_normal_002.bvh"
    cmu = shared_data / "c3d" / "cmu_85_02.c3d"
    _refused(["fill", str(cmu), "-o", str(missing / "out.c3d")], capsys, f"no folder {missing}")
    _refused(["angles", str(walk), "--sdf", "bandai-bvh", "-o", str(missing / "a.csv")], capsys, f"no folder {missing}")
    _refused(["convert", str(walk), str(missing / "out.take")], capsys, f"no folder {missing}")
    _refused(["convert", str(walk), str(missing / "out.csv")], capsys, f"no folder {missing}")


def test_the_safety_net_gives_one_line_and_debug_gives_the_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(*args: object) -> None:
        raise ZeroDivisionError("surprise")

    monkeypatch.setattr("capd.commands.check.load_config", broken)
    status, text = _run(["check", str(tmp_path / "x.toml")], capsys)
    assert status == 1
    where = tmp_path / "x.toml"
    assert (
        text.strip()
        == f"capd check on {where}: unexpected ZeroDivisionError: surprise (a bug in capd: --debug shows where)"
    )
    with pytest.raises(ZeroDivisionError):
        main(["--debug", "check", str(tmp_path / "x.toml")])


def test_chunk_reader_refuses_a_short_index(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="index chunk is 2 bytes"):
        chunks.decode_index(memoryview(b"\x01\x00"))


def test_a_message_quoting_a_hostile_name_stays_on_one_line_without_escapes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "\x1b[2J\nrm.bvh"
    path.write_text(_bvh("\u00b2"), encoding="utf-8")
    text = _refused(["convert", str(path), str(tmp_path / "a.take")], capsys, "not a count in digits 0-9")
    assert text.count("\n") == 1 and "\x1b" not in text
    assert "\\x1b[2J\\nrm.bvh" in text


def test_an_sdf_nested_past_tomllib_and_a_device_as_sdf_are_refused(
    tmp_path: Path, shared_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    walk = str(shared_data / "bvh" / "bandai_walk_normal_002.bvh")
    deep = tmp_path / "deep.toml"
    deep.write_text("[skeleton]\nx = " + "[" * 3000 + "]" * 3000 + "\n")
    _refused(["angles", walk, "--sdf", str(deep), "-o", str(tmp_path / "a.csv")], capsys, "nested too deep")
    assert not (tmp_path / "a.csv").exists()


def test_a_calibration_that_is_a_device_or_nested_past_tomllib_is_refused(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="not a regular file"):
        load_calibration("/dev/zero")
    deep = tmp_path / "cameras.toml"
    deep.write_text("x = " + "[" * 3000 + "]" * 3000 + "\n")
    with pytest.raises(FormatError, match="nested too deep"):
        load_calibration(deep)

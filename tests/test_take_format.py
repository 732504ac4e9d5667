"""The take format: chunk round trips, writer and reader, index seek, names, recovery, damage."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from capd.cli import main
from capd.errors import FormatError, OutputError
from capd.frame import Channel, ChannelKind, Frame, JointFrame, RigLayout
from capd.takes import chunks
from capd.takes.chunks import BadChunk, Chunk, Kind
from capd.takes.model import FrameBlock, RawRecord, TakeData, TakeHeader
from capd.takes.reader import TakeReader, read_take
from capd.takes.writer import RecordingTake, sanitise_name, write_take

RATE_HZ = 240.0
START_NS = 5_000_000_000


def sensor_layout(count: int = 3) -> RigLayout:
    return RigLayout("rig", [Channel(f"s{i}", ChannelKind.SENSOR, "fastrak", i + 1) for i in range(count)])


def make_frames(count: int, channels: int = 3, seed: int = 0, joints: bool = False) -> list[Frame]:
    rng = np.random.default_rng(seed)
    frames = []
    for k in range(count):
        frame = Frame.empty(channels, seq=k, t_host_ns=START_NS + round(k * 1e9 / RATE_HZ))
        frame.positions[:] = rng.normal(size=(channels, 3))
        rotations = rng.normal(size=(channels, 4))
        frame.rotations[:] = rotations / np.linalg.norm(rotations, axis=1, keepdims=True)
        frame.valid[:] = rng.random(channels) > 0.2
        frame.filled[:] = rng.random(channels) > 0.8
        frame.residual[:] = rng.random(channels) * 1e-3
        frame.t_device_ns = k * 1000 if k % 2 else None
        frame.timecode = f"01:00:00:{k % 24:02d}" if k % 3 == 0 else None
        if joints:
            frame.joints = JointFrame(
                names=["hips", "head"],
                positions=rng.normal(size=(2, 3)),
                local_rotations=np.tile([0.0, 0.0, 0.0, 1.0], (2, 1)),
                global_rotations=np.tile([0.0, 0.0, 0.0, 1.0], (2, 1)),
                euler_deg=rng.normal(size=(2, 3)),
                euler_orders=["ZXY", "ZXY"],
                valid=np.array([True, False]),
            )
        frame.unlabelled = rng.normal(size=(k % 4, 3)) if k % 5 == 0 else None
        frames.append(frame)
    return frames


def header(layout: RigLayout | None = None) -> TakeHeader:
    return TakeHeader(layout or sensor_layout(), RATE_HZ, START_NS, 1_700_000_000 * 10**9, timecode="01:00:00:00")


def assert_frames_equal(a: Frame, b: Frame) -> None:
    assert (a.seq, a.t_host_ns, a.t_device_ns, a.timecode) == (b.seq, b.t_host_ns, b.t_device_ns, b.timecode)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.rotations, b.rotations)
    np.testing.assert_array_equal(a.valid, b.valid)
    np.testing.assert_array_equal(a.filled, b.filled)
    np.testing.assert_array_equal(a.residual, b.residual)
    assert (a.unlabelled is None) == (b.unlabelled is None)
    if a.unlabelled is not None and b.unlabelled is not None:
        np.testing.assert_array_equal(a.unlabelled, b.unlabelled)
    assert (a.joints is None) == (b.joints is None)
    if a.joints is not None and b.joints is not None:
        assert list(a.joints.names) == list(b.joints.names)
        np.testing.assert_array_equal(a.joints.positions, b.joints.positions)
        np.testing.assert_array_equal(a.joints.euler_deg, b.joints.euler_deg)
        np.testing.assert_array_equal(a.joints.valid, b.joints.valid)


@given(st.integers(1, 40), st.integers(1, 6), st.booleans(), st.integers(0, 2**16))
def test_frames_chunk_round_trip(count: int, channels: int, joints: bool, seed: int) -> None:
    frames = make_frames(count, channels, seed, joints)
    block = FrameBlock.from_frames(frames)
    payload = chunks.encode_frames(block, with_rotations=True)
    layout = (["hips", "head"], ["ZXY", "ZXY"]) if joints else None
    decoded = chunks.decode_frames(memoryview(payload), layout)
    for original, back in zip(frames, decoded.frames(), strict=True):
        assert_frames_equal(original, back)


def test_marker_only_frames_omit_rotations_and_read_back_as_identity() -> None:
    block = FrameBlock.from_frames(make_frames(5))
    with_rotations = chunks.encode_frames(block, with_rotations=True)
    without = chunks.encode_frames(block, with_rotations=False)
    assert len(with_rotations) - len(without) == 5 * 3 * 4 * 8
    decoded = chunks.decode_frames(memoryview(without), None)
    np.testing.assert_array_equal(decoded.rotations[..., 3], 1.0)
    np.testing.assert_array_equal(decoded.positions, block.positions)


def test_chunk_crc_catches_any_flipped_byte() -> None:
    encoded = chunks.encode_chunk(Kind.RAW, chunks.encode_raw(RawRecord("dev", 12, b"\x01\x02\x03")))
    assert isinstance(chunks.read_chunk(encoded, 0), Chunk)
    for position in range(len(encoded)):
        damaged = bytearray(encoded)
        damaged[position] ^= 0x40
        assert not isinstance(chunks.read_chunk(bytes(damaged), 0), Chunk), position
    assert chunks.read_chunk(encoded[:-1], 0) is None


def test_walk_skips_one_damaged_payload_and_resyncs_on_a_damaged_head() -> None:
    sync = chunks.encode_chunk(Kind.SYNC, chunks.encode_sync(chunks.SyncPoint(0, 0, 0)))
    raw = [chunks.encode_chunk(Kind.RAW, chunks.encode_raw(RawRecord("d", i, bytes([i]) * 5))) for i in range(4)]
    data = bytearray(raw[0] + raw[1] + sync + raw[2] + raw[3])
    data[len(raw[0]) + 14] ^= 0xFF  # raw[1]'s payload
    items = list(chunks.walk(bytes(data), 0))
    assert [type(i).__name__ for i in items] == ["Chunk", "BadChunk", "Chunk", "Chunk", "Chunk"]
    data = bytearray(raw[0] + raw[1] + sync + raw[2] + raw[3])
    data[len(raw[0]) + 1] ^= 0xFF  # raw[1]'s length: only the sync mark gets the walk back
    items = list(chunks.walk(bytes(data), 0))
    bad = [i for i in items if isinstance(i, BadChunk)]
    assert len(bad) == 1
    assert bad[0].end == len(raw[0]) + len(raw[1])
    assert sum(isinstance(i, Chunk) for i in items) == 4


def test_closed_take_round_trips_every_frame_and_raw_record(tmp_path: Path) -> None:
    frames = make_frames(500, joints=True)
    take = RecordingTake(tmp_path, "session", header(), 0.25)
    take.file.write_raw(RawRecord("fastrak", START_NS - 10, b"hello"))
    take.file.write_frames(frames[:250])
    take.file.write_raw(RawRecord("fastrak", frames[250].t_host_ns, b"\x00\xff"))
    take.file.write_frames(frames[250:])
    path = take.finish()
    assert path == tmp_path / "session.take"
    assert not (tmp_path / "session.take.part").exists()
    with TakeReader(path) as reader:
        assert reader.closed
        assert reader.frame_count == 500
        assert reader.header.timecode == "01:00:00:00"
        assert reader.header.layout.names == ["s0", "s1", "s2"]
        data = reader.read()
    assert [r.data for r in data.raw] == [b"hello", b"\x00\xff"]
    for original, back in zip(frames, data.frames.frames(), strict=True):
        assert_frames_equal(original, back)


def test_seek_by_index_lands_on_the_sync_point_before_the_time(tmp_path: Path) -> None:
    target = tmp_path / "long.take"
    frames = make_frames(int(RATE_HZ) * 10)
    data = TakeData(header(), FrameBlock.from_frames(frames))
    write_take(target, data)
    with TakeReader(target) as reader:
        middle = START_NS + 5 * 10**9
        offset = reader.seek_offset(middle)
        assert 0 < offset < target.stat().st_size // 2 + 4096
        first_block = next(reader.blocks(start_ns=middle))
        assert first_block.t_host_ns[0] >= middle
        assert first_block.t_host_ns[0] - middle < 1e9 / RATE_HZ
        window = list(reader.blocks(start_ns=middle, end_ns=middle + 10**9))
        assert sum(len(b) for b in window) == 241  # both ends included


def test_names_are_sanitised_and_never_overwrite(tmp_path: Path) -> None:
    assert sanitise_name("../../etc/passwd") == "etc_passwd"
    assert sanitise_name("a/b\\c d") == "a_b_c_d"
    assert sanitise_name("...") == "take"
    assert "/" not in sanitise_name("x/../../y")
    (tmp_path / "take1.take").write_bytes(b"not ours")
    first = RecordingTake(tmp_path, "take1", header(), 0.25)
    second = RecordingTake(tmp_path, "take1", header(), 0.25)
    assert first.part_path.name == "take1-2.take.part"
    assert second.part_path.name == "take1-3.take.part"
    for take in (first, second):
        take.finish()
    assert (tmp_path / "take1.take").read_bytes() == b"not ours"
    outside = RecordingTake(tmp_path / "inner", "../escape", header(), 0.25)
    assert outside.part_path.parent == tmp_path / "inner"
    outside.finish()


def test_write_take_refuses_an_existing_file_unless_forced(tmp_path: Path) -> None:
    target = tmp_path / "x.take"
    target.write_bytes(b"keep me")
    data = TakeData(header(), FrameBlock.from_frames(make_frames(3)))
    with pytest.raises(FormatError, match="exists already"):
        write_take(target, data)
    assert target.read_bytes() == b"keep me"
    write_take(target, data, force=True)
    assert read_take(target).frame_count == 3


def test_takes_folder_that_cannot_be_made_is_an_output_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_bytes(b"")
    with pytest.raises(OutputError, match="cannot create takes folder"):
        RecordingTake(blocker / "takes", "x", header(), 0.25)


def _unclosed_take(folder: Path, frames: list[Frame]) -> Path:
    take = RecordingTake(folder, "crashed", header(), 0.25)
    take.file.write_frames(frames)
    take.abandon()
    return take.part_path


def test_unclosed_take_is_read_by_scanning_and_recovered(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    frames = make_frames(300)
    part = _unclosed_take(tmp_path, frames)
    with part.open("ab") as handle:
        handle.write(chunks.encode_chunk(Kind.RAW, chunks.encode_raw(RawRecord("d", 1, b"x" * 50)))[:30])
    with TakeReader(part) as reader:
        assert not reader.closed
        assert reader.frame_count == 300
        assert reader.report is not None
        assert [d.reason for d in reader.report.damage] == ["torn: the file ends inside this chunk"]
    assert main(["takes", "verify", str(part)]) == 0
    assert "verify: ok" in capsys.readouterr().out
    assert main(["takes", "recover", str(part)]) == 0
    recovered = tmp_path / "crashed.take"
    assert not part.exists()
    with TakeReader(recovered) as reader:
        assert reader.closed
        assert reader.recovered
        assert reader.frame_count == 300
        assert_frames_equal(frames[-1], reader.read().frames.frame(299))


def test_corrupted_chunk_in_the_middle_is_skipped_and_reported(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    frames = make_frames(480)
    target = tmp_path / "damaged.take"
    take = RecordingTake(tmp_path, "damaged", header(), 0.25)
    for frame in frames:
        take.file.write_frames([frame])
    take.finish()
    with TakeReader(target) as reader:
        middle = reader.seek_offset(START_NS + 10**9) + 200
    with target.open("r+b") as handle:
        handle.seek(middle)
        handle.write(b"\xde\xad\xbe\xef" * 4)
    with TakeReader(target) as reader:
        report = reader.scan()
        data = reader.read()
    assert report.damage
    assert 240 <= report.damage[0].frames_before <= 241
    lost = 480 - len(data.frames)
    assert 1 <= lost <= 2
    assert data.frames.seq[0] == 0
    assert data.frames.seq[-1] == 479
    assert main(["takes", "verify", str(target)]) == 1
    out = capsys.readouterr().out
    assert "damage: bytes" in out
    assert "frame(s) missing after seq" in out
    assert "verify: damaged" in out


@pytest.mark.parametrize("content", [b"", b"CAPDTAKE", b"garbage " * 100, chunks.encode_preamble() + b"\x00" * 64])
def test_not_a_take_is_one_line_and_exit_2(tmp_path: Path, content: bytes, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bad.take"
    path.write_bytes(content)
    assert main(["takes", "verify", str(path)]) == 2
    assert main(["takes", "info", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2
    assert all(str(path) in line for line in err)


def test_list_and_info_show_devices_duration_and_state(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    frames = make_frames(243)
    del frames[100:103]  # three frames the device never delivered
    data = TakeData(header(), FrameBlock.from_frames(frames))
    data.header.devices = [{"name": "fastrak", "family": "fastrak"}]
    write_take(tmp_path / "one.take", data)
    _unclosed_take(tmp_path, make_frames(10))
    assert main(["takes", "list", "--takes", str(tmp_path)]) == 0
    listing = capsys.readouterr().out
    assert "one.take" in listing
    assert "1.01 s" in listing
    assert "3 missing" in listing
    assert "fastrak" in listing
    assert "crashed.take.part" in listing
    assert "not closed" in listing
    assert main(["takes", "info", "one", "--takes", str(tmp_path)]) == 0
    info = capsys.readouterr().out
    assert "frames:    240" in info
    assert "rate:      240 Hz" in info
    assert "gaps:      3 frames missing in 1 gaps" in info
    assert "3 after seq 99" in info
    assert os.fspath(tmp_path / "one.take") in info


@pytest.fixture(scope="module")
def unclosed_bytes(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, int, list[int]]:
    """A never-closed take's bytes (one frame per chunk), where its chunks start, its frames' seqs."""
    folder = tmp_path_factory.mktemp("cut")
    take = RecordingTake(folder, "cut", header(), 0.02)
    frames = make_frames(60)
    for frame in frames:
        take.file.write_frames([frame])
    take.abandon()
    data = take.part_path.read_bytes()
    with TakeReader(take.part_path) as reader:
        data_start = reader.data_start
    return data, data_start, [f.seq for f in frames]


@given(cut=st.integers(0, 10**6))
def test_a_take_cut_anywhere_after_its_header_reads_as_a_prefix(
    tmp_path_factory: pytest.TempPathFactory, unclosed_bytes: tuple[bytes, int, list[int]], cut: int
) -> None:
    data, data_start, seqs = unclosed_bytes
    cut = data_start + cut % (len(data) - data_start + 1)
    path = tmp_path_factory.mktemp("cut") / "cut.take.part"
    path.write_bytes(data[:cut])
    with TakeReader(path) as reader:
        read = [int(s) for block in reader.blocks() for s in block.seq]
    whole_chunks = [c for c in chunks.walk(data[:cut], data_start) if isinstance(c, Chunk) and c.kind == Kind.FRAMES]
    assert read == seqs[: len(whole_chunks)]


@given(position=st.integers(0, 10**6), value=st.integers(1, 255))
def test_a_byte_damaged_anywhere_after_the_header_never_stops_the_reader(
    tmp_path_factory: pytest.TempPathFactory, unclosed_bytes: tuple[bytes, int, list[int]], position: int, value: int
) -> None:
    data, data_start, seqs = unclosed_bytes
    position = data_start + position % (len(data) - data_start)
    damaged = bytearray(data)
    damaged[position] ^= value
    path = tmp_path_factory.mktemp("flip") / "flip.take.part"
    path.write_bytes(bytes(damaged))
    with TakeReader(path) as reader:
        read = [int(s) for block in reader.blocks() for s in block.seq]
        report = reader.scan()
    assert report.damage
    assert read == sorted(read)
    assert set(read) <= set(seqs)
    assert len(read) >= len(seqs) - 6  # one chunk, or at most a sync interval of them


def test_frames_before_joints_were_solved_read_as_missing_joints(tmp_path: Path) -> None:
    frames = make_frames(20, joints=True)
    for frame in frames[:8]:
        frame.joints = None
    take = RecordingTake(tmp_path, "solve", header(), 0.25)
    take.file.write_frames(frames)
    data = read_take(take.finish())
    assert data.frames.joints is not None
    assert not data.frames.joints.valid[:8].any()
    np.testing.assert_array_equal(data.frames.joints.valid[8:], [[True, False]] * 12)
    assert data.frames.frame(3).joints is not None

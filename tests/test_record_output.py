"""The take output: never blocks, counts overflow, fsyncs on its interval, stops cleanly on a write
error; and ``capd record`` end to end on the embedded simulated rig, then ``replay --raw``."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from capd.clock import FakeClock
from capd.errors import OutputError
from capd.frame import Channel, ChannelKind, Frame, RigLayout
from capd.outputs import output_spec
from capd.outputs.take import TakeOptions, TakeOutput
from capd.rig_context import offline_context
from capd.takes.reader import TakeReader

LAYOUT = RigLayout("rig", [Channel(f"s{i}", ChannelKind.SENSOR, "fastrak", i + 1) for i in range(4)])


def build(tmp_path: Path, clock: FakeClock, **options: object) -> TakeOutput:
    spec = output_spec("take")
    assert spec is not None
    options_ = TakeOptions(folder=str(tmp_path), name="t", **options)  # type: ignore[arg-type]
    output = spec.build(options_, offline_context(LAYOUT, 120.0, clock=clock))
    assert isinstance(output, TakeOutput)
    return output


def frame(k: int, clock: FakeClock) -> Frame:
    result = Frame.empty(4, seq=k, t_host_ns=clock.now_ns())
    result.valid[:] = True
    result.positions[:] = k
    return result


def drain(output: TakeOutput) -> None:
    """Run the worker loop once over what is queued (``stop`` already set), on this thread."""
    stop = threading.Event()
    stop.set()
    output.worker()(stop)


def test_frames_and_raw_bytes_are_recorded_in_order_and_renamed_on_close(tmp_path: Path, fake_clock: FakeClock) -> None:
    output = build(tmp_path, fake_clock)
    assert output.accepts_raw
    output.describe([{"name": "fastrak", "family": "fastrak"}])
    output.open()
    assert output.path == tmp_path / "t.take.part"
    for k in range(10):
        output.raw("fastrak", fake_clock.now_ns(), bytes([k]))
        output.send(frame(k, fake_clock))
        fake_clock.advance(1 / 120)
    drain(output)
    assert output.status()["frames"] == 10
    output.close()
    output.close()
    assert output.path == tmp_path / "t.take"
    with TakeReader(output.path) as reader:
        assert reader.header.devices == [{"name": "fastrak", "family": "fastrak"}]
        assert reader.header.rate_hz == 120.0
        data = reader.read()
    assert [r.data for r in data.raw] == [bytes([k]) for k in range(10)]
    assert list(data.frames.positions[:, 0, 0]) == list(range(10))


def test_a_full_queue_is_counted_never_blocking(tmp_path: Path, fake_clock: FakeClock) -> None:
    output = build(tmp_path, fake_clock, queue_frames=5)
    output.open()
    for k in range(8):
        output.send(frame(k, fake_clock))
    status = output.status()
    assert status["dropped"] == 3
    assert status["queued"] == 5
    output.close()
    assert output.status()["frames"] == 5


def test_fsync_runs_on_its_interval(tmp_path: Path, fake_clock: FakeClock) -> None:
    output = build(tmp_path, fake_clock, fsync_interval_s=0.25)
    output.open()
    for k in range(100):
        output.send(frame(k, fake_clock))
        drain(output)
        fake_clock.advance(0.01)
    assert output.status()["fsyncs"] == 3  # after 0.25, 0.5 and 0.75 s of the 1 s
    output.close()


def test_a_write_error_stops_recording_with_a_clear_error_and_a_valid_take(
    tmp_path: Path, fake_clock: FakeClock, monkeypatch: pytest.MonkeyPatch
) -> None:
    output = build(tmp_path, fake_clock)
    output.open()
    for k in range(5):
        output.send(frame(k, fake_clock))
    drain(output)
    real_write = os.write
    part_size = (tmp_path / "t.take.part").stat().st_size

    def full_disk(descriptor: int, data: bytes | memoryview) -> int:
        if os.fstat(descriptor).st_ino == (tmp_path / "t.take.part").stat().st_ino:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_write(descriptor, data)

    monkeypatch.setattr(os, "write", full_disk)
    output.send(frame(5, fake_clock))
    drain(output)
    status = output.status()
    assert not status["recording"]
    assert "recording stopped" in status["error"]
    assert "the disk is full" in status["error"]
    output.send(frame(6, fake_clock))
    assert output.status()["not_recorded"] == 1
    output.close()
    monkeypatch.setattr(os, "write", real_write)
    part = tmp_path / "t.take.part"
    assert part.stat().st_size == part_size
    with TakeReader(part) as reader:
        assert reader.frame_count == 5


def test_unknown_name_fields_fail_at_open(tmp_path: Path, fake_clock: FakeClock) -> None:
    output = build(tmp_path, fake_clock)
    object.__setattr__(output.options, "name", "take-{user}")
    with pytest.raises(OutputError, match=r"only \{date\} and \{time\}"):
        output.open()


@pytest.mark.pty
@pytest.mark.slow
def test_capd_record_then_replay_raw_re_drives_the_real_driver(tmp_path: Path) -> None:
    record = subprocess.run(
        [sys.executable, "-m", "capd", "record", "--duration", "1.5", "--takes", str(tmp_path), "--name", "sim"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert record.returncode == 0, record.stderr
    take = tmp_path / "sim.take"
    assert record.stdout.startswith(str(take))
    with TakeReader(take) as reader:
        frames = reader.frame_count
        assert frames > 10
        assert reader.summary["raw_records"] > 0
        assert reader.header.devices[0]["family"] == "fastrak"
    config = tmp_path / "rig.toml"
    config.write_text(
        '[rig]\nname = "default"\n\n[[device]]\nname = "fastrak"\ndriver = "fastrak"\nlink = "sim://fastrak"\n'
    )
    replay = subprocess.run(
        [sys.executable, "-m", "capd", "replay", str(take), "--raw", "--config", str(config)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert replay.returncode == 0, replay.stderr
    replayed = int(replay.stdout.split(":")[-1].split()[0])
    assert abs(replayed - frames) <= 2, replay.stdout

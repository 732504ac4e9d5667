"""Small things an operator meets: file modes follow the umask, a full disk leaves no empty take,
no traceback from a foreign ``--interface``, a library's logged exception, or Ctrl-C."""

from __future__ import annotations

import errno
import logging
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from capd.cli import OneLineFormatter, main
from capd.files import write_text_atomically
from capd.frame import Channel, ChannelKind, RigLayout
from capd.takes.model import FrameBlock, TakeData, TakeHeader
from capd.takes.reader import recover
from capd.takes.writer import RecordingTake, TakeFile, write_take
from tests.conftest import ROOT

LAYOUT = RigLayout("r", [Channel("s1", ChannelKind.SENSOR, "dev", 1)])
HEADER = TakeHeader(layout=LAYOUT, rate_hz=100.0, host_start_ns=0, wall_start_ns=0)


@pytest.fixture
def umask_002() -> Iterator[None]:
    previous = os.umask(0o002)
    yield
    os.umask(previous)


def _mode(path: Path) -> int:
    return path.stat().st_mode & 0o777


def test_every_file_capd_writes_gets_the_umasks_mode(tmp_path: Path, umask_002: None) -> None:
    write_text_atomically(tmp_path / "angles.csv", "a,b\n", force=False)
    block = FrameBlock.of_size(3, 1)
    write_take(tmp_path / "converted.take", TakeData(HEADER, block))
    recording = RecordingTake(tmp_path / "takes", "live", HEADER, 0.25)
    recording.file.write_block(block)
    recording.abandon()
    recovered, _ = recover(recording.part_path)
    finished = RecordingTake(tmp_path / "takes", "closed", HEADER, 0.25)
    finished.file.write_block(block)
    closed = finished.finish()
    for path in (tmp_path / "angles.csv", tmp_path / "converted.take", recovered, closed):
        assert _mode(path) == 0o664, path


def test_the_service_unit_sets_a_umask() -> None:
    unit = (ROOT / "systemd" / "capd.service").read_text()
    assert "\nUMask=0027\n" in unit


def _full_disk(self: TakeFile, data: bytes) -> None:
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_record_onto_a_full_disk_leaves_no_empty_part(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(TakeFile, "_append", _full_disk)  # every write of the take fails, as on a full disk
    config = tmp_path / "rig.toml"
    config.write_text(
        '[[device]]\nname = "ft"\ndriver = "fastrak"\nlink = "sim://fastrak?stations=4"\n'
        '[control]\nlisten = "127.0.0.1:0"\n[http]\nlisten = "127.0.0.1:0"\n[discovery]\nenabled = false\n'
    )
    takes = tmp_path / "takes"
    handlers = {number: signal.getsignal(number) for number in (signal.SIGINT, signal.SIGTERM)}
    try:
        status = main(["record", "-c", str(config), "--name", "full", "--duration", "1", "--takes", str(takes)])
    finally:
        for number, handler in handlers.items():
            signal.signal(number, handler)
    err = capsys.readouterr().err
    assert status == 1, err
    assert "No space left on device" in err
    assert list(takes.iterdir()) == []


def test_a_take_abandoned_before_its_first_frame_leaves_nothing(tmp_path: Path) -> None:
    recording = RecordingTake(tmp_path, "empty", HEADER, 0.25)
    recording.abandon()
    assert list(tmp_path.iterdir()) == []
    kept = RecordingTake(tmp_path, "one", HEADER, 0.25)
    kept.file.write_block(FrameBlock.of_size(1, 1))
    kept.abandon()
    assert [p.name for p in tmp_path.iterdir()] == ["one.take.part"]


def test_discover_through_a_foreign_address_fails_cleanly_and_sends_nothing(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_zeroconf(*args: object, **kwargs: object) -> None:
        raise AssertionError("zeroconf was started for an address that is not this machine's")

    monkeypatch.setattr("capd.discovery.Zeroconf", no_zeroconf)
    assert main(["discover", "--interface", "10.9.9.9", "--timeout", "0.1"]) == 2
    assert capsys.readouterr().err.strip() == (
        "capd: --interface 10.9.9.9: not an address of this machine (ip address lists them)"
    )
    assert main(["discover", "--interface", "not-an-ip", "--timeout", "0.1"]) == 2


def test_a_logged_library_exception_is_one_line_unless_debug() -> None:
    try:
        raise OSError(errno.ENETUNREACH, "Network is unreachable")
    except OSError:
        record = logging.LogRecord(
            "zeroconf", logging.WARNING, __file__, 1, "Error with socket %d", (9,), sys.exc_info()
        )
    line = OneLineFormatter("%(name)s %(message)s", debug=False).format(record)
    assert line == "zeroconf Error with socket 9 (OSError: [Errno 101] Network is unreachable)"
    assert "Traceback" in OneLineFormatter("%(name)s %(message)s", debug=True).format(record)


def test_ctrl_c_while_a_command_is_still_starting_is_quiet(monkeypatch: pytest.MonkeyPatch) -> None:
    def interrupted(*args: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr("capd.cli.build_parser", interrupted)
    assert main(["sim", "fastrak"]) == 130


def test_ctrl_c_on_capd_sim_stops_it_without_a_traceback(tmp_path: Path) -> None:
    process = subprocess.Popen(
        [sys.executable, "-m", "capd", "sim", "fastrak", "--stations", "2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert process.stdout is not None
        path = process.stdout.readline().strip()
        assert path.startswith("/dev/")
        process.send_signal(signal.SIGINT)
        _, err = process.communicate(timeout=20)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 0, err
    assert "Traceback" not in err
    assert "capd sim: stopped" in err

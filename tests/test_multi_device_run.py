"""``capd run`` with simulated devices of several families in one rig: one frame of the actor per cycle over OSC."""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from capd.config import build_config, parse_toml
from capd.errors import ConfigError
from tests.osc_receiver import HELD_UP_BUFFER_BYTES, OscReceiver

FREE_PORTS = ("--http", "127.0.0.1:0", "--control", "127.0.0.1:0")  # never a fixed port in a test
CAPD = [sys.executable, "-m", "capd"]
# A daemon streams within a few seconds, but its imports alone take 15-35 s on a loaded 2-core machine.
FIRST_FRAMES_S = 60.0
CHANNELS = ["lib-1", "lib2-1", "fob-1", "fob-2", "iso-1"]
# No HTTP API, OSC control port or mDNS: their fixed ports would collide with other capd runs.
QUIET = "[http]\nenabled = false\n\n[control]\nenabled = false\n\n[discovery]\nenabled = false\n\n"


@pytest.fixture
def receiver() -> Iterator[OscReceiver]:
    osc = OscReceiver(buffer_bytes=HELD_UP_BUFFER_BYTES)
    yield osc
    osc.close()


def frames_of(messages: list[tuple[str, list[Any]]], rig: str) -> list[dict[str, list[Any]]]:
    """The messages regrouped per frame: each ``/frame`` and the sensor messages after it."""
    frames: list[dict[str, list[Any]]] = []
    for address, args in messages:
        if address == f"/capd/{rig}/frame":
            frames.append({"frame": args})
        elif address.startswith(f"/capd/{rig}/sensor/") and frames:
            frames[-1][address.rsplit("/", 1)[1]] = args
    return frames


class FramesWithEveryDeviceValid:
    """Frames in which every channel reports valid, counted as they arrive: a condition for
    ``OscReceiver.wait_until`` (called on each datagram, so it reads only the new messages)."""

    def __init__(self, rig: str, channels: list[str], wanted: int) -> None:
        self.rig, self.channels, self.wanted = rig, channels, wanted
        self.read = 0
        self.frame: dict[str, list[Any]] | None = None
        self.valid: list[dict[str, list[Any]]] = []
        self.last_invalid: list[str] = list(channels)

    def _close_frame(self) -> None:
        if self.frame is not None:
            invalid = [c for c in self.channels if c not in self.frame or self.frame[c][7] != 1]
            if invalid:
                self.last_invalid = invalid
            else:
                self.valid.append(self.frame)

    def __call__(self, messages: list[tuple[str, list[Any]]]) -> bool:
        for address, args in messages[self.read :]:
            if address == f"/capd/{self.rig}/frame":
                self._close_frame()
                self.frame = {"frame": args}
            elif address.startswith(f"/capd/{self.rig}/sensor/") and self.frame is not None:
                self.frame[address.rsplit("/", 1)[1]] = args
        self.read = len(messages)
        return len(self.valid) >= self.wanted


@pytest.mark.slow
def test_two_liberties_a_flock_and_an_isotrak_stream_one_frame_per_leader_cycle(
    tmp_path: Path, receiver: OscReceiver
) -> None:
    config = tmp_path / "studio.toml"
    config.write_text(
        QUIET + '[rig]\nname = "studio"\n\n'
        '[[device]]\nname = "lib"\ndriver = "liberty"\nlink = "sim://liberty?sensors=1"\nsensors = [1]\n\n'
        '[[device]]\nname = "lib2"\ndriver = "liberty"\nlink = "sim://liberty?sensors=1"\nsensors = [1]\n\n'
        '[[device]]\nname = "fob"\ndriver = "flock"\nlink = "sim://flock?sensors=2"\nbirds = 2\n\n'
        '[[device]]\nname = "iso"\ndriver = "isotrak"\nlink = "sim://isotrak?sensors=1"\nstations = [1]\n\n'
        f'[[output]]\nkind = "osc"\ndestinations = ["127.0.0.1:{receiver.port}"]\n'
    )
    check = subprocess.run([*CAPD, "check", str(config)], capture_output=True, text=True, timeout=60, check=False)
    assert check.returncode == 0, check.stderr
    # Each device starts in its own time (the Flock's birds are woken one by one; beside stress-ng
    # a device's start-up may be retried): wait for the frames where all of them stream together.
    streaming = FramesWithEveryDeviceValid("studio", CHANNELS, 201)
    process = subprocess.Popen([*CAPD, "run", *FREE_PORTS, "-c", str(config)], stderr=subprocess.PIPE, text=True)
    waited: AssertionError | None = None
    try:
        receiver.wait_until(streaming, FIRST_FRAMES_S + 30)
    except AssertionError as error:
        waited = error
    finally:
        process.send_signal(signal.SIGTERM)
        _, err = process.communicate(timeout=10)
    assert waited is None, (
        f"{len(streaming.valid)} frames with every device valid ({waited}); "
        f"not valid in the last frame: {streaming.last_invalid}; capd said: {err[-1500:]}"
    )
    assert process.returncode == 0, err
    assert "Traceback" not in err
    with receiver._changed:
        messages = list(receiver.received.messages)
    frames = frames_of(messages, "studio")
    assert all(set(CHANNELS) <= set(frame) for frame in frames), "every frame carries every sensor"
    last = streaming.valid[-200:]
    sequences = [f["frame"][0] for f in last]
    assert sequences == list(range(sequences[0], sequences[0] + len(last))), "no frame lost or repeated"
    span_s = (last[-1]["frame"][2] - last[0]["frame"][2]) / 1e9  # the Liberty's own clock, not the reader's
    assert (len(last) - 1) / span_s == pytest.approx(240.0, rel=0.1), "one frame per Liberty cycle"
    for frame in last:
        for channel in CHANNELS:
            x, _y, _z, qx, qy, qz, qw = frame[channel][:7]
            assert abs(qx * qx + qy * qy + qz * qz + qw * qw - 1.0) < 1e-3
            assert 0.2 < x < 1.0  # every performer stands about 0.6 m in front of its source


@pytest.mark.parametrize(("family", "sensors"), [("liberty", 4), ("patriot", 2), ("isotrak", 2), ("flock", 1)])
@pytest.mark.slow
def test_capd_sim_and_capd_run_agree_with_no_options(
    family: str, sensors: int, tmp_path: Path, receiver: OscReceiver
) -> None:
    link = tmp_path / f"{family}0"
    quiet = tmp_path / "quiet.toml"
    quiet.write_text(QUIET)
    sim = subprocess.Popen(
        [*CAPD, "sim", family, "--link", str(link)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert sim.stdout is not None
        assert sim.stdout.readline().strip() == str(link)
        run = subprocess.Popen(
            [
                *CAPD,
                "run",
                *FREE_PORTS,
                "-c",
                str(quiet),
                "--device",
                f"{family}=serial://{link}",
                "--osc",
                f"127.0.0.1:{receiver.port}",
            ],
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            last = receiver.wait_for(f"/capd/default/sensor/{family}-{sensors}", 20, FIRST_FRAMES_S)
        finally:
            run.send_signal(signal.SIGTERM)
            _, err = run.communicate(timeout=10)
        assert run.returncode == 0, err
    finally:
        sim.send_signal(signal.SIGTERM)
        _, sim_err = sim.communicate(timeout=10)
    assert sim.returncode == 0, sim_err
    assert any(args[7] == 1 for args in last)


def test_check_lists_every_problem_of_every_family_at_once() -> None:
    text = (
        '[[device]]\nname = "lib"\ndriver = "liberty"\nlink = "sim://liberty"\nsensors = [0, 17]\nunits = "feet"\n\n'
        '[[device]]\nname = "pat"\ndriver = "patriot"\nlink = "serial:///dev/ttyUSB0"\nsensors = [3]\n\n'
        '[[device]]\nname = "iso"\ndriver = "isotrak"\nlink = "sim://isotrak"\nhemisphere = [1, 0]\n\n'
        '[[device]]\nname = "fob"\ndriver = "flock"\nlink = "sim://flock"\nrecord_format = "matrix"\n'
        'init = ["F1 4C"]\nboresight = true\n'
    )
    with pytest.raises(ConfigError) as caught:
        build_config(parse_toml(text, "studio.toml"), "studio.toml")
    where = sorted(p.where for p in caught.value.problems)
    assert where == [
        "device[0].sensors",
        "device[0].units",
        "device[1].sensors",
        "device[2].hemisphere",
        "device[3].boresight",
        "device[3].record_format",
    ]
    good = build_config(
        parse_toml(
            text.replace('units = "feet"', "")
            .replace("[0, 17]", "[1, 16]")
            .replace("[3]", "[2]")
            .replace("[1, 0]", "[0, 0, 1]")
            .replace('"matrix"', '"position/matrix"')
            .replace("boresight = true", ""),
            "studio.toml",
        ),
        "studio.toml",
    )
    assert [d.family.name for d in good.devices] == ["liberty", "patriot", "isotrak", "flock"]


@pytest.mark.slow
def test_a_liberty_hs_on_usb_streams_every_sensor_at_240_hz(tmp_path: Path, receiver: OscReceiver) -> None:
    config = tmp_path / "hs.toml"
    config.write_text(
        QUIET
        + '[rig]\nname = "hs"\n\n[[device]]\nname = "hs"\ndriver = "liberty"\nlink = "sim://liberty?usb=1&sensors=8"\n'
        f'sensors = {list(range(1, 9))}\n\n[[output]]\nkind = "osc"\ndestinations = ["127.0.0.1:{receiver.port}"]\n'
    )
    process = subprocess.Popen([*CAPD, "run", *FREE_PORTS, "-c", str(config)], stderr=subprocess.PIPE, text=True)
    try:
        receiver.wait_for("/capd/hs/frame", 720, FIRST_FRAMES_S)
    finally:
        process.send_signal(signal.SIGTERM)
        _, err = process.communicate(timeout=10)
    assert process.returncode == 0, err
    with receiver._changed:
        frames = frames_of(list(receiver.received.messages), "hs")[-480:]
    assert all({f"hs-{s}" for s in range(1, 9)} <= set(frame) for frame in frames)
    span_s = (frames[-1]["frame"][2] - frames[0]["frame"][2]) / 1e9  # the unit's own clock, not the reader's
    assert (len(frames) - 1) / span_s == pytest.approx(240.0, rel=0.05)
    assert all(frame["frame"][2] >= 0 for frame in frames), "the unit's own time stamp is passed on"

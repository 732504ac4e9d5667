"""capd's hand-written OSC encoder gives python-osc's bytes, and liblo's oscdump reads the stream."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pythonosc.osc_bundle_builder import OscBundleBuilder
from pythonosc.osc_message import OscMessage
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.osc_packet import OscPacket

import capd
from capd import osc
from capd.frame import Channel, ChannelKind, Frame, RigLayout
from capd.outputs.osc import SCHEMA_VERSION, FrameEncoder

FREE_PORTS = ("--http", "127.0.0.1:0", "--control", "127.0.0.1:0")  # never a fixed port in a test

LAYOUT = RigLayout(
    "default",
    [Channel(f"fastrak-{i}", ChannelKind.SENSOR, "fastrak", i) for i in range(1, 5)]
    + [Channel("LKNE", ChannelKind.MARKER, "optical", 1)],
)
float32 = st.floats(allow_nan=False, allow_infinity=False, width=32)


def python_osc_message(address: str, tags: str, args: list[float]) -> bytes:
    return _built(address, tags, args).dgram


@given(st.lists(float32, min_size=7, max_size=7), st.booleans(), st.booleans(), float32)
def test_sensor_message_bytes_equal_python_osc(values: list[float], valid: bool, filled: bool, residual: float) -> None:
    template = osc.MessageTemplate("/capd/default/sensor/fastrak-1", "fffffffiif")
    args = [*values, int(valid), int(filled), residual]
    assert template.pack(*args) == python_osc_message(template.address, template.tags, args)


def test_frame_bundle_bytes_equal_python_osc() -> None:
    frame = Frame.empty(len(LAYOUT), seq=42, t_host_ns=123_456_789_000)
    frame.positions[:] = np.arange(15).reshape(5, 3) / 7.0
    frame.rotations[1] = (0.5, 0.5, 0.5, 0.5)
    frame.valid[:4] = True
    frame.filled[2] = True
    frame.residual[4] = 0.001
    frame.t_device_ns = 5_000_000
    wall_s = 1_700_000_000.5
    (datagram,) = FrameEncoder(LAYOUT, payload=1472).datagrams(frame, osc.ntp_timetag(round(wall_s * 1e9)), 0.25)

    reference = OscBundleBuilder(wall_s)  # type: ignore[arg-type]  # python-osc takes float seconds
    schema = OscMessageBuilder("/capd/default/schema")
    for tag, value in (("s", "capd"), ("i", SCHEMA_VERSION), ("s", capd.__version__)):
        schema.add_arg(value, tag)
    reference.add_content(schema.build())
    reference.add_content(_built("/capd/default/frame", "ihhf", [42, 123_456_789_000, 5_000_000, 0.25]))
    for index, channel in enumerate(LAYOUT.channels):
        flags = [int(frame.valid[index]), int(frame.filled[index]), float(frame.residual[index])]
        position = [float(v) for v in frame.positions[index]]
        if channel.kind is ChannelKind.MARKER:
            reference.add_content(_built(f"/capd/default/marker/{channel.name}", "fffiif", position + flags))
        else:
            rotation = [float(v) for v in frame.rotations[index]]
            reference.add_content(
                _built(f"/capd/default/sensor/{channel.name}", "fffffffiif", position + rotation + flags)
            )
    assert datagram == reference.build().dgram


def _built(address: str, tags: str, args: list[float]) -> OscMessage:
    builder = OscMessageBuilder(address)
    for tag, arg in zip(tags, args, strict=True):
        builder.add_arg(arg, tag)
    return builder.build()


def test_timetags_are_python_oscs_for_the_frames_wall_time() -> None:
    # python-osc's decoder turns timetags into local-time datetimes, so compare the builder's bytes.
    wall_ns = 1_700_000_000_250_000_000
    ours = osc.bundle(osc.ntp_timetag(wall_ns), [osc.message("/x", [1])])
    builder_message = OscMessageBuilder("/x")
    builder_message.add_arg(1, "i")
    reference = OscBundleBuilder(wall_ns / 1e9)  # type: ignore[arg-type]  # float seconds, as documented
    reference.add_content(builder_message.build())
    assert ours == reference.build().dgram


def test_bundles_split_under_the_payload_and_keep_every_message_in_order() -> None:
    messages = [osc.message(f"/capd/r/sensor/s{i}", [float(i)] * 10) for i in range(60)]
    datagrams = osc.split_into_bundles(osc.IMMEDIATELY, messages, 508)
    assert len(datagrams) > 1
    assert all(len(d) <= 508 for d in datagrams)
    decoded = [m.message.dgram for d in datagrams for m in OscPacket(d).messages]
    assert decoded == messages
    with pytest.raises(ValueError, match="cannot fit"):
        osc.split_into_bundles(osc.IMMEDIATELY, messages, 40)


@pytest.mark.external
def test_liblo_oscdump_prints_the_default_stream() -> None:
    oscdump = shutil.which("oscdump")
    if oscdump is None:
        pytest.skip("liblo's oscdump is not installed (apt-get install liblo-tools)")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    dump = subprocess.Popen([oscdump, "-L", str(port)], stdout=subprocess.PIPE, text=True)
    run = subprocess.Popen(
        [sys.executable, "-m", "capd", "run", *FREE_PORTS, "--osc", f"127.0.0.1:{port}"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: list[str] = []
    try:
        assert dump.stdout is not None
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and sum("/sensor/fastrak-4 " in line for line in lines) < 5:
            line = dump.stdout.readline()
            if not line:
                break
            lines.append(line)
    finally:
        run.terminate()
        run.communicate(timeout=10)
        dump.terminate()
        dump.communicate(timeout=10)
    frames = [line for line in lines if "/capd/default/frame ihhf" in line]
    sensors = [line for line in lines if "/capd/default/sensor/fastrak-4 fffffffiif" in line]
    assert len(frames) >= 5
    assert len(sensors) >= 5
    assert run.returncode == 0

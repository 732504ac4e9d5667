"""Real outside receivers read both schemas: liblo's oscdump prints every address, and tshark's OSC
dissector finds no malformed packet in a capture of the live streams on loopback."""

from __future__ import annotations

import select
import shutil
import socket
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from capd.clock import FakeClock, MonotonicClock
from capd.config import build_config, default_config_text, parse_toml
from capd.frame import Frame
from capd.outputs.osc import OscOptions, OscOutput
from capd.outputs.vmc import VmcOptions, VmcOutput
from capd.pipeline import Pipeline
from capd.rig import build_rig
from tests.test_osc_schema import LAYOUT, full_frame
from tests.test_vmc import _default_layout

pytestmark = pytest.mark.external
WAIT_S = 15.0
BROKEN_BUNDLE = b"#bundle\x00" + (1).to_bytes(8, "big") + (64).to_bytes(4, "big") + b"/x\x00\x00,f\x00\x00"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.skip(f"{name} is not installed (apt-get install liblo-tools tshark)")
    return path


def oscdump_lines(port: int, wanted: Callable[[list[str]], bool], poke: Callable[[], None]) -> list[str]:
    """Run ``oscdump -L port``, calling ``poke`` (send something) until ``wanted(lines)``."""
    dump = subprocess.Popen([tool("oscdump"), "-L", str(port)], stdout=subprocess.PIPE, text=True)
    lines: list[str] = []
    try:
        assert dump.stdout is not None
        deadline = time.monotonic() + WAIT_S
        while not wanted(lines) and time.monotonic() < deadline:
            poke()
            readable, _, _ = select.select([dump.stdout], [], [], 0.05)
            while readable:
                line = dump.stdout.readline()
                if not line:
                    break
                lines.append(line)
                readable, _, _ = select.select([dump.stdout], [], [], 0)
    finally:
        dump.terminate()
        dump.communicate(timeout=10)
    return lines


CAPD_LINES = (
    "/capd/studio/schema sis",
    "/capd/studio/frame ihhf",
    "/capd/studio/timecode s",
    "/capd/studio/sensor/head fffffffiif",
    "/capd/studio/marker/LKNE fffiif",
    "/capd/studio/unlabelled ifff",
    "/capd/studio/joint/pelvis sffffffffffffffi",
    "/capd/studio/joint/left_knee sffffffffffffffi",
)
VMC_LINES = (
    '/VMC/Ext/Bone/Pos sfffffff "Hips"',
    '/VMC/Ext/Bone/Pos sfffffff "RightHand"',
    '/VMC/Ext/Root/Pos sfffffff "root"',
    "/VMC/Ext/OK iiii 1 3 0 1",
    "/VMC/Ext/T f",
)


def has_all(expected: tuple[str, ...]) -> Callable[[list[str]], bool]:
    return lambda lines: all(any(e in line for line in lines) for e in expected)


def test_oscdump_prints_every_address_of_the_capd_schema() -> None:
    port = free_port()
    clock = FakeClock()
    output = OscOutput(OscOptions(destinations=[f"127.0.0.1:{port}"]), LAYOUT, clock)
    output.open()
    try:
        lines = oscdump_lines(port, has_all(CAPD_LINES), lambda: output.send(full_frame()))
    finally:
        output.close()
    for expected in CAPD_LINES:
        assert any(expected in line for line in lines), expected
    assert any('"01:02:03:04"' in line for line in lines)


def test_oscdump_prints_every_vmc_message() -> None:
    port = free_port()
    clock = FakeClock()
    output = VmcOutput(VmcOptions(destinations=[f"127.0.0.1:{port}"]), _default_layout(), clock)
    output.open()

    def poke() -> None:
        output.send(Frame.empty(4, seq=1, t_host_ns=clock.now_ns()))
        clock.advance(0.01)

    try:
        lines = oscdump_lines(port, has_all(VMC_LINES), poke)
    finally:
        output.close()
    for expected in VMC_LINES:
        assert any(expected in line for line in lines), expected


def test_tshark_finds_no_malformed_packet_in_the_live_streams(tmp_path: Path) -> None:
    tshark = tool("tshark")
    osc_port, vmc_port = free_port(), free_port()
    capture = tmp_path / "capd.pcapng"
    dumper = subprocess.Popen(
        [
            tshark,
            "-i",
            "lo",
            "-f",
            f"udp port {osc_port} or udp port {vmc_port}",
            "-a",
            "duration:4",
            "-w",
            str(capture),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert dumper.stderr is not None
    started = ""
    deadline = time.monotonic() + WAIT_S
    while "Capturing on" not in started and time.monotonic() < deadline:
        line = dumper.stderr.readline()
        if not line:
            break
        started += line
    if "Capturing on" not in started:
        dumper.kill()
        dumper.communicate()
        pytest.skip(f"tshark cannot capture on lo here: {started.strip()}")
    data = parse_toml(default_config_text(), "(embedded default)")
    data["output"] = [
        {"kind": "osc", "destinations": [f"127.0.0.1:{osc_port}"]},
        {"kind": "vmc", "destinations": [f"127.0.0.1:{vmc_port}"]},
    ]
    data["control"] = {"enabled": False}
    data["http"] = {"enabled": False}
    data["discovery"] = {"enabled": False}
    with Pipeline(build_rig(build_config(data, "(test rig)"), MonotonicClock())) as pipeline:
        deadline = time.monotonic() + WAIT_S
        while pipeline.frames_out < 30 and time.monotonic() < deadline:  # the capture is surely running by now
            pipeline.stop_event.wait(0.05)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as control_sample:
            # One bundle that lies about its element's size: the check below must see exactly this one.
            control_sample.sendto(BROKEN_BUNDLE, ("127.0.0.1", osc_port))
        dumper.communicate(timeout=WAIT_S)
        frames = pipeline.frames_out
    assert frames > 30
    decoded = subprocess.run(
        [tshark, "-r", str(capture), "--enable-heuristic", "osc_udp", "-T", "fields", "-e", "osc.message.header.path"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    paths = {p for line in decoded.stdout.split() for p in line.split(",")}
    assert {
        "/capd/default/frame",
        "/capd/default/sensor/fastrak-1",
        "/capd/default/schema",
        "/VMC/Ext/Bone/Pos",
        "/VMC/Ext/Root/Pos",
        "/VMC/Ext/OK",
        "/VMC/Ext/T",
    } <= paths
    malformed = subprocess.run(
        [
            tshark,
            "-r",
            str(capture),
            "--enable-heuristic",
            "osc_udp",
            "-Y",
            "_ws.malformed || _ws.expert.severity >= warning",
            "-T",
            "fields",
            "-e",
            "udp.length",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert malformed.stdout.split() == [str(len(BROKEN_BUNDLE) + 8)]  # the UDP length of the broken one
    counted = subprocess.run(
        [tshark, "-r", str(capture), "--enable-heuristic", "osc_udp", "-Y", "osc"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert len(counted.stdout.splitlines()) > 60

"""UDP fan-out: a refusing consumer, a multicast group and live receivers; add/remove while running; decimation."""

from __future__ import annotations

import itertools
import socket
from collections.abc import Iterator

import numpy as np
import pytest

from capd.clock import FakeClock
from capd.frame import Channel, ChannelKind, Frame, RigLayout
from capd.outputs.osc import OscOptions, OscOutput
from capd.outputs.udp import Decimator, parse_destination

GROUP = "239.255.77.77"
LAYOUT = RigLayout("fan", [Channel(f"s{i}", ChannelKind.SENSOR, "dev", i) for i in range(16)])
FRAMES = 200


class Receiver:
    """A bound UDP socket that counts the frames it gets (``/capd/fan/frame`` messages)."""

    def __init__(self, multicast: bool = False) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
        if multicast:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind((GROUP, 0))
            membership = socket.inet_aton(GROUP) + socket.inet_aton("127.0.0.1")
            self.sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
        else:
            self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.sock.settimeout(2.0)

    def frames(self, expected: int) -> list[int]:
        """The sequence numbers of the frames received, reading until ``expected`` or a 2 s lull."""
        marker = b"/capd/fan/frame\x00"
        seen: list[int] = []
        while len(seen) < expected:
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                break
            at = data.find(marker)
            if at >= 0:
                seen.append(int.from_bytes(data[at + 24 : at + 28], "big"))
        return seen

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def receivers() -> Iterator[list[Receiver]]:
    made = [Receiver(), Receiver()]
    yield made
    for receiver in made:
        receiver.close()


def closed_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def frame(seq: int, clock: FakeClock) -> Frame:
    out = Frame.empty(len(LAYOUT), seq=seq, t_host_ns=clock.now_ns())
    out.positions[:] = np.random.default_rng(seq).normal(size=(len(LAYOUT), 3))
    out.valid[:] = True
    return out


def multicast_receiver() -> Receiver:
    try:
        return Receiver(multicast=True)
    except OSError as exc:
        pytest.skip(f"this machine's loopback cannot join multicast group {GROUP}: {exc}")


def test_every_live_receiver_gets_every_frame_beside_a_refusing_a_stuck_one_and_a_group(
    receivers: list[Receiver], fake_clock: FakeClock
) -> None:
    group = multicast_receiver()
    refusing = closed_port()
    stuck = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a consumer that never reads: its buffer fills
    stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1024)
    stuck.bind(("127.0.0.1", 0))
    destinations = [
        f"127.0.0.1:{refusing}",
        f"127.0.0.1:{receivers[0].port}",
        f"127.0.0.1:{stuck.getsockname()[1]}",
        f"{GROUP}:{group.port}?ttl=0&interface=127.0.0.1",
        f"127.0.0.1:{receivers[1].port}",
    ]
    output = OscOutput(OscOptions(destinations=destinations), LAYOUT, fake_clock)
    output.open()
    try:
        for seq in range(FRAMES):
            output.send(frame(seq, fake_clock))
            fake_clock.advance(1 / 240)
        got = [r.frames(FRAMES) for r in (*receivers, group)]
        status = output.status()["destinations"]
    finally:
        output.close()
        group.close()
        stuck.close()
    for seen in got:
        assert seen == list(range(FRAMES))
    refused = status[f"127.0.0.1:{refusing}"]
    assert refused["refused"] > 0
    assert refused["state"] == "refused"
    for receiver in receivers:
        assert status[f"127.0.0.1:{receiver.port}"]["refused"] == 0
        assert status[f"127.0.0.1:{receiver.port}"]["state"] == "ok"
        assert status[f"127.0.0.1:{receiver.port}"]["datagrams"] >= FRAMES


def test_destinations_are_added_and_removed_while_frames_flow(receivers: list[Receiver], fake_clock: FakeClock) -> None:
    first, second = receivers
    output = OscOutput(OscOptions(destinations=[f"127.0.0.1:{first.port}"]), LAYOUT, fake_clock)
    output.open()
    try:
        for seq in range(10):
            output.send(frame(seq, fake_clock))
            fake_clock.advance(0.01)
        output.add_destination(f"127.0.0.1:{second.port}")
        for seq in range(10, 20):
            output.send(frame(seq, fake_clock))
            fake_clock.advance(0.01)
        assert output.remove_destination(f"127.0.0.1:{first.port}")
        assert not output.remove_destination("127.0.0.1:1")
        for seq in range(20, 30):
            output.send(frame(seq, fake_clock))
            fake_clock.advance(0.01)
        assert first.frames(20) == list(range(20))
        assert second.frames(20) == list(range(10, 30))
        assert list(output.status()["destinations"]) == [f"127.0.0.1:{second.port}"]
    finally:
        output.close()


def test_an_output_decimates_to_its_own_rate_and_the_latest_frame_wins(
    receivers: list[Receiver], fake_clock: FakeClock
) -> None:
    options = OscOptions(destinations=[f"127.0.0.1:{receivers[0].port}"], rate_hz=60.0)
    output = OscOutput(options, LAYOUT, fake_clock)
    output.open()
    try:
        for seq in range(240):  # one second at 240 Hz, with a little jitter
            output.send(frame(seq, fake_clock))
            fake_clock.advance(1 / 240 + (0.0002 if seq % 2 else -0.0002))
        seen = receivers[0].frames(60)
    finally:
        output.close()
    assert len(seen) == 60
    assert all(b - a == 4 for a, b in itertools.pairwise(seen))
    assert output.status()["skipped"] == 180


def test_decimator_restarts_its_grid_after_a_stall() -> None:
    decimator = Decimator(100.0)
    assert decimator.due(0)
    assert not decimator.due(5_000_000)
    assert decimator.due(10_000_000)
    assert decimator.due(500_000_000)  # a stall: next due 10 ms after this, not a burst of catch-up frames
    assert not decimator.due(505_000_000)
    assert decimator.due(510_000_000)
    assert Decimator(0.0).due(1)


def test_destination_syntax() -> None:
    group = parse_destination("239.1.2.3:9000?ttl=4&interface=127.0.0.1")
    assert (group.host, group.port, group.ttl, group.interface) == ("239.1.2.3", 9000, 4, "127.0.0.1")
    assert group.multicast
    assert parse_destination("[::1]:9000").text == "[::1]:9000"
    for bad in ("nohost", "127.0.0.1:0", "127.0.0.1:9000?ttl=1", "239.1.2.3:9?hops=2", "239.1.2.3:9?ttl=300"):
        with pytest.raises(ValueError, match=r"HOST:PORT|ttl|unknown destination option|multicast"):
            parse_destination(bad)

"""Fan-out benchmark: the cost of one more UDP destination per frame, live, refusing and multicast; not a test.

Sends a capd-schema frame of 16 sensors (plus, with ``--joints``, 24 joints: several datagrams)
through ``OscOutput.send`` to N destinations on loopback and prints microseconds per frame,
and the slope: the cost each extra destination adds. Receivers are drained between batches,
outside the timing.

    .venv/bin/python bench/fanout.py [--frames 3000] [--joints]
"""

from __future__ import annotations

import argparse
import socket
import time

import numpy as np
from scipy.spatial.transform import Rotation

from capd.clock import FakeClock
from capd.frame import Channel, ChannelKind, Frame, JointFrame, RigLayout
from capd.outputs.osc import OscOptions, OscOutput

GROUP = "239.255.77.78"
BATCH = 250


def frame_of(layout: RigLayout, joints: bool) -> Frame:
    rng = np.random.default_rng(0)
    frame = Frame.empty(len(layout), seq=1, t_host_ns=10**9)
    frame.positions[:] = rng.normal(size=(len(layout), 3))
    frame.rotations[:] = Rotation.random(len(layout), rng=1).as_quat()
    frame.valid[:] = True
    if joints:
        rotations = Rotation.random(24, rng=2).as_quat()
        frame.joints = JointFrame(
            [f"j{j}" for j in range(24)],
            rng.normal(size=(24, 3)),
            rotations,
            rotations,
            np.zeros((24, 3)),
            ["ZXY"] * 24,
            np.ones(24, dtype=bool),
        )
    return frame


def receiver(multicast: bool = False) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 * 1024 * 1024)
    if multicast:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((GROUP, 0))
        membership = socket.inet_aton(GROUP) + socket.inet_aton("127.0.0.1")
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
    else:
        sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    return sock


def drain(sockets: list[socket.socket]) -> None:
    for sock in sockets:
        try:
            while True:
                sock.recv(65535)
        except BlockingIOError:
            pass


def closed_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def measure(destinations: list[str], sockets: list[socket.socket], frames: int, joints: bool) -> float:
    """Microseconds per frame (encode once, send to every destination)."""
    clock = FakeClock()
    layout = RigLayout("bench", [Channel(f"s{i}", ChannelKind.SENSOR, "liberty", i) for i in range(16)])
    output = OscOutput(OscOptions(destinations=destinations, timetag="immediate"), layout, clock)
    frame = frame_of(layout, joints)
    output.open()
    spent = 0.0
    try:
        for _ in range(frames // BATCH):
            start = time.perf_counter()
            for _ in range(BATCH):
                output.send(frame)
            spent += time.perf_counter() - start
            drain(sockets)
    finally:
        output.close()
    return spent / (frames // BATCH * BATCH) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--joints", action="store_true", help="add 24 joints (several datagrams per frame)")
    args = parser.parse_args()
    live = [receiver() for _ in range(16)]
    print("kind       destinations  µs/frame")
    rows: list[tuple[int, float]] = []
    for count in (1, 2, 4, 8, 16):
        targets = [f"127.0.0.1:{s.getsockname()[1]}" for s in live[:count]]
        cost = measure(targets, live[:count], args.frames, args.joints)
        rows.append((count, cost))
        print(f"live       {count:>12}  {cost:>8.1f}")
    slope = np.polyfit([c for c, _ in rows], [t for _, t in rows], 1)
    print(f"each extra live destination adds {slope[0]:.2f} µs per frame (encoding, shared: {slope[1]:.1f} µs)")
    refused = [f"127.0.0.1:{closed_port()}" for _ in range(8)]
    with_refused = measure([*refused, f"127.0.0.1:{live[0].getsockname()[1]}"], live[:1], args.frames, args.joints)
    print(f"refusing   {8:>12}  {with_refused:>8.1f}  (+1 live; ICMP port unreachable, counted, not retried)")
    try:
        group = receiver(multicast=True)
    except OSError as exc:
        print(f"multicast  skipped: loopback cannot join {GROUP}: {exc}")
    else:
        target = f"{GROUP}:{group.getsockname()[1]}?ttl=0&interface=127.0.0.1"
        print(f"multicast  {1:>12}  {measure([target], [group], args.frames, args.joints):>8.1f}  (one group member)")
        group.close()
    for sock in live:
        sock.close()


if __name__ == "__main__":
    main()

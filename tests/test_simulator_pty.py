"""The pty server: what a full pty refuses is lost and counted, on the side that lost it, and one
thread serves several units, each at its own pace."""

from __future__ import annotations

import os
import select
import threading
import time

from capd.clock import MonotonicClock
from capd.drivers.liberty import protocol as lp
from capd.drivers.liberty.driver import output_list
from capd.simulators.liberty import LibertyModel
from capd.simulators.pty import LATE_NS, PtyServer, serve_together

BURST = 100 * 1024  # more than any pty holds


class Talker:
    """A unit that puts ``chunks`` on the line, one at each ``poll``, and hears nothing."""

    baud = 115200

    def __init__(self, chunks: list[bytes]) -> None:
        self.chunks = chunks

    def receive(self, data: bytes, now_ns: int) -> None:
        del data, now_ns

    def poll(self, now_ns: int) -> bytes:
        del now_ns
        return self.chunks.pop(0) if self.chunks else b""

    def next_event_ns(self) -> int | None:
        return None


def host_reads(server: PtyServer) -> bytes:
    """Everything the host side of ``server``'s pty has to read now."""
    with open(server.device_path, "rb", buffering=0) as host:
        os.set_blocking(host.fileno(), False)
        data = bytearray()
        while select.select([host], [], [], 0)[0]:
            chunk = host.read(65536)
            if not chunk:
                break
            data += chunk
        return bytes(data)


def test_what_a_full_pty_refuses_is_lost_and_counted_and_what_it_took_arrives_in_order() -> None:
    sent = bytes(range(256)) * (BURST // 256)
    server = PtyServer(Talker([sent, b"late" * 100]), MonotonicClock())
    try:
        server.exchange(False, 1_000, 1_000)  # on time: the host has simply not read
        assert 0 < server.bytes_out < len(sent)
        assert server.bytes_out + server.bytes_lost == len(sent)
        assert server.bytes_lost_late == 0 and server.late_writes == 0
        late_ns = LATE_NS + 3_000_000
        server.exchange(False, 2_000, 2_000 + late_ns)  # the simulator wrote late, into the full pty
        assert server.bytes_lost == len(sent) - server.bytes_out + 400
        assert server.bytes_lost_late == 400 and server.late_writes == 1
        assert server.most_late_ns == late_ns
        assert host_reads(server) == sent[: server.bytes_out]  # what it took, in order, then nothing
    finally:
        server.close()


def streaming_liberty(sensors: int) -> LibertyModel:
    # A line speed the pty carries (the host sets none), at a pace whose bytes the pty holds for
    # seconds: a test thread held up on a loaded machine loses none.
    model = LibertyModel(sensors=sensors, baud=921600, rate_hz=60.0)
    now = time.monotonic_ns()
    model.set_origin(now)
    items = ",".join(map(str, output_list("quaternion")))
    for command in ("F1", f"O*,{items}", "C"):
        model.receive(command.encode("ascii") + b"\r", now)
    return model


def test_one_thread_serves_several_units_each_every_cycle_in_order() -> None:
    models = [streaming_liberty(sensors) for sensors in (2, 3)]
    clock = MonotonicClock()
    servers = [PtyServer(model, clock) for model in models]
    hosts = [os.open(server.device_path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY) for server in servers]
    stop = threading.Event()
    thread = threading.Thread(target=serve_together, args=(servers, stop), name="test-sims")
    thread.start()
    decoders = [lp.RecordDecoder() for _ in models]
    for decoder in decoders:
        decoder.set_output_list(output_list("quaternion"))
    records: list[list[lp.PnoRecord]] = [[], []]
    try:
        deadline = time.monotonic() + 30
        while min(len(r) for r in records) < 30 * 3 and time.monotonic() < deadline:
            for readable in select.select(hosts, [], [], 0.5)[0]:
                unit = hosts.index(readable)
                decoded = decoders[unit].feed(os.read(readable, 65536))
                records[unit] += [r for r in decoded if isinstance(r, lp.PnoRecord)]
    finally:
        stop.set()
        thread.join(5)
        for host in hosts:
            os.close(host)
        for server in servers:
            server.close()
    for model, got in zip(models, records, strict=True):
        stations = [r.station for r in got]
        assert stations[: 2 * model.sensors] == list(range(1, model.sensors + 1)) * 2
        counts = [r.frame_count for r in got if r.station == model.sensors and r.frame_count is not None]
        assert len(counts) >= 30 and counts == list(range(counts[0], counts[0] + len(counts)))  # every cycle
    assert all(server.bytes_lost == 0 for server in servers)

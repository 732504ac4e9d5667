"""The studio monitor's cost: frames a second delivered to 1 and 5 pages, the daemon's CPU per page,
and the frame path's latency with the pages open.

    python bench/monitor.py [--frames N] [--pages 0,5,1,0,5] [--page-rate HZ] [--browser]

Each case runs bench/latency_families.py's Liberty rig (``capd run`` in its own process reading a
simulated 16-sensor Liberty at 240 Hz on a pty through the real driver, OSC to a loopback
receiver) with the HTTP listener on, while PAGES clients watch ``/live``. A client is a WebSocket
that asks for the display rate ``--page-rate``, takes each frame and acknowledges it as the page
does (``--browser``: real pages in a headless Chromium instead, which costs the machine far more
than the daemon). The clients run in another process at the lowest priority (pages stand for
browsers, mostly on other machines); the daemon's CPU is read from ``/proc`` over the middle of
the run. Cases run in the order given, so 0 and 5 pages alternate on the same machine in one
run; the load average is printed beside each.

Latency is a frame's datagram received here less the write that carried the last record of that
frame (sensor 16's, found by the Liberty timestamp it carries, which capd sends as the frame's
device time): the benches' matching (``UnitWrites.stamped`` and ``carried_latencies_ms``)
in bench/latency.py. Not the last write before the frame's host time:
that host time is de-jittered (``capd/clock_filter.py``), lowered onto the least-delayed
arrivals, so whenever this side wrote a cycle later than its best it falls before that write
and the frame would be charged to the write before, a whole 4.2 ms cycle more (1505 of 1799
frames in one run, when this script printed both). Also printed: how long after the unit sampled each cycle
this side wrote it (the simulated line's 0.8 ms, plus this process's own lateness, which on a
loaded machine makes the latency's tail and is not capd's), and capd's own figure (last byte in
→ frame encoded, from the frame message).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import resource
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import tornado.httpclient
import tornado.websocket
from latency import UnitWrites, capd_on_a_pty, carried_latencies_ms, summary, write_times
from latency_families import CASES, family_config, serve_unit
from playwright.sync_api import sync_playwright
from pythonosc.osc_packet import OscPacket

from capd.frame import Frame
from capd.outputs.tap import FrameTap
from capd.simulators.liberty import LibertyModel
from capd.web.live import FrameEncoder

RIG = CASES["liberty"]  # 16 sensors at 240 Hz, as a Liberty HS delivers them
STATIONS, RATE_HZ = RIG.sensors, 240.0
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


async def _watch(port: int, seconds: float, rate_hz: float) -> dict[str, Any]:
    url = f"ws://127.0.0.1:{port}/live"
    request = tornado.httpclient.HTTPRequest(url, headers={"Origin": f"http://127.0.0.1:{port}"})
    deadline = time.monotonic() + 30
    while True:
        try:
            client = await tornado.websocket.websocket_connect(request)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.1)
    assert client.protocol is not None
    client.protocol.set_nodelay(True)  # as a browser's WebSocket does: each ack goes out at once
    client.write_message(json.dumps({"rate_hz": rate_hz}))
    arrivals: list[float] = []
    sequences: list[int] = []
    end: float | None = None
    while end is None or time.monotonic() < end:
        try:
            message = await asyncio.wait_for(client.read_message(), 5.0)
        except TimeoutError:
            break
        if message is None:
            break
        if isinstance(message, bytes):
            arrivals.append(time.monotonic())
            sequences.append(int(np.frombuffer(message[:8], "<f8")[0]))
            client.write_message("ack")
            if end is None:
                end = arrivals[0] + seconds
    client.close()
    span = arrivals[-1] - arrivals[0] if len(arrivals) > 1 else 0.0
    return {
        "frames": len(arrivals),
        "fps": (len(arrivals) - 1) / span if span else 0.0,
        "skipped": int(np.sum(np.maximum(np.diff(sequences) - 1, 0))) if len(sequences) > 1 else 0,
    }


async def _watch_all(port: int, pages: int, seconds: float, rate_hz: float) -> list[dict[str, Any]]:
    return list(await asyncio.gather(*(_watch(port, seconds, rate_hz) for _ in range(pages))))


def _browser_pages(port: int, pages: int, seconds: float) -> list[dict[str, Any]]:
    with tempfile.TemporaryDirectory() as profile, sync_playwright() as playwright:
        context = playwright.chromium.launch_persistent_context(
            profile, executable_path="/usr/bin/chromium", args=CHROMIUM_FLAGS, headless=True
        )
        opened = []
        deadline = time.monotonic() + 30
        for _ in range(pages):
            page = context.new_page()
            while True:
                try:
                    page.goto(f"http://127.0.0.1:{port}/")
                    break
                except Exception:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.2)
            opened.append(page)
        for page in opened:
            page.wait_for_function(
                "() => Number(document.getElementById('frames-received').textContent) > 0", timeout=30_000
            )
        start = [int(p.locator("#frames-received").inner_text()) for p in opened]
        began = time.monotonic()
        time.sleep(seconds)
        span = time.monotonic() - began
        results = []
        for page, before in zip(opened, start, strict=True):
            received = int(page.locator("#frames-received").inner_text()) - before
            results.append(
                {"frames": received, "fps": received / span, "drawn_hz": float(page.locator("#live-rate").inner_text())}
            )
        context.close()
        return results


def clients_main(port: int, pages: int, seconds: float, rate_hz: float, browser: bool) -> None:
    # The pages stand for browsers, in a studio mostly on other machines: on this one they yield
    # the cores to capd rather than starve the daemon they measure.
    os.nice(19)
    if browser:
        results = _browser_pages(port, pages, seconds)
    else:
        results = asyncio.run(_watch_all(port, pages, seconds, rate_hz))
    print(json.dumps(results))


class CpuSampler:
    """The CPU seconds of one process, sampled every 0.25 s on a thread of its own."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.samples: list[tuple[float, float]] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        ticks = os.sysconf("SC_CLK_TCK")
        while not self.stop.wait(0.25):
            try:
                fields = Path(f"/proc/{self.pid}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                return
            self.samples.append((time.monotonic(), (int(fields[11]) + int(fields[12])) / ticks))

    def middle_percent(self) -> float:
        self.stop.set()
        self.thread.join()
        samples = self.samples
        if len(samples) < 8:
            return float("nan")
        (t0, c0), (t1, c1) = samples[len(samples) // 3], samples[-3]
        return 100.0 * (c1 - c0) / (t1 - t0)


class Measured(NamedTuple):
    """One case's frames: latency (ms) from the write that carried each one's last record, how
    long after the unit sampled that cycle this side wrote it (the simulated line's time and this
    process's own lateness, not capd's), and capd's own last byte in → encoded."""

    latency_ms: np.ndarray
    written_late_ms: np.ndarray
    capd_ms: np.ndarray


def serve_liberty(master: int, receiver: socket.socket, seconds: float, capd: subprocess.Popen[str]) -> Measured:
    """The simulated Liberty on ``master`` at its own pace for ``seconds`` after the first frame
    and ``SETTLE_S`` more, every write and datagram kept with its time, matched afterwards."""
    model = RIG.model()
    assert isinstance(model, LibertyModel)
    writes = UnitWrites(lambda: model.continuous)
    received: list[tuple[int, bytes]] = []
    settled_ns = serve_unit(
        model,
        master,
        receiver,
        capd,
        seconds,
        wrote=writes.wrote,
        got=lambda sock: received.append((time.monotonic_ns(), sock.recv(65535))),
        first_frame=lambda: bool(received),
        unit="Liberty",
    )
    return _match(model, writes, received, settled_ns)


def _match(model: LibertyModel, writes: UnitWrites, received: list[tuple[int, bytes]], from_ns: int) -> Measured:
    """Each frame received after ``from_ns`` against the write that carried its last record."""
    carried = writes.stamped(model, STATIONS)
    frames: list[tuple[int, int, float]] = []  # arrival, device time (ms), capd's own latency
    device_ns, capd_ms = -1, 0.0
    last = f"/capd/bench/sensor/unit-{STATIONS}"
    for arrived, data in received:
        for timed in OscPacket(data).messages:
            message = timed.message
            if message.address == "/capd/bench/frame":
                device_ns, capd_ms = message.params[2], message.params[3]
            elif message.address == last and arrived >= from_ns and device_ns // 1_000_000 in carried:
                frames.append((arrived, device_ns // 1_000_000, capd_ms))
    latency = carried_latencies_ms(write_times(carried), [f[:2] for f in frames])
    late = [(carried[stamp][0] - model.cycle_start_ns(carried[stamp][1])) / 1e6 for _, stamp, _ in frames]
    return Measured(latency, np.array(late), np.array([own for _, _, own in frames]))


def run_case(
    pages: int, frames: int, browser: bool, live_rate_hz: float, page_rate_hz: float
) -> tuple[Measured, list[dict[str, Any]], float]:
    port = free_port()
    http = f'[http]\nlisten = "127.0.0.1:{port}"\nlive_rate_hz = {live_rate_hz}\n'
    seconds = frames / RATE_HZ
    rig = capd_on_a_pty(
        lambda tty, osc_port: family_config(RIG, tty, osc_port).replace("[http]\nenabled = false\n", http)
    )
    with rig as (master, receiver, capd):
        watchers = None
        if pages:
            watchers = subprocess.Popen(
                [
                    sys.executable,
                    __file__,
                    "--clients",
                    str(port),
                    str(pages),
                    str(seconds * 0.8),
                    str(page_rate_hz),
                    *(["--browser"] if browser else []),
                ],
                stdout=subprocess.PIPE,
                text=True,
            )
        sampler = CpuSampler(capd.pid)
        measured = serve_liberty(master, receiver, seconds, capd)
        cpu = sampler.middle_percent()
        results: list[dict[str, Any]] = []
        if watchers is not None:
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            out, _ = watchers.communicate(timeout=120)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)  # capd runs on: only the clients were reaped
            results = json.loads(out)
            spent = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
            results[0]["clients_cpu_s"] = spent
    return measured, results, cpu


def frame_path_cost(repeats: int = 20000) -> tuple[float, float]:
    """What pages add, load-independent, in microseconds for 16 sensors: ``FrameTap.send`` (on
    the frame path, whatever the number of pages), and ``FrameEncoder.encode`` (on the HTTP
    loop's thread, once a pushed frame for every page)."""
    frame = Frame.empty(STATIONS, seq=1, t_host_ns=1)
    frame.t_last_byte_ns = 1
    tap = FrameTap()
    start = time.perf_counter()
    for _ in range(repeats):
        tap.send(frame)
    sending = (time.perf_counter() - start) / repeats * 1e6
    encoder = FrameEncoder()
    start = time.perf_counter()
    for _ in range(repeats):
        encoder.encode(frame, 1000)
    return sending, (time.perf_counter() - start) / repeats * 1e6


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--clients":
        clients_main(
            int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5]), "--browser" in sys.argv
        )
        return 0
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=4800, help="frames per case (240 a second)")
    parser.add_argument("--pages", default="0,5,1,0,5", help="how many pages watch, per case, in this order")
    parser.add_argument("--browser", action="store_true", help="real Chromium pages instead of WebSocket clients")
    parser.add_argument("--live-rate", type=float, default=120.0, help="[http] live_rate_hz: most frames a page gets")
    parser.add_argument("--page-rate", type=float, default=60.0, help="the display rate each page asks for")
    args = parser.parse_args()
    # A rig lock folder of this run's own: other benchmarks on the host run rigs named "bench" too.
    with tempfile.TemporaryDirectory(prefix="capd-bench-monitor-") as runtime:
        os.environ["XDG_RUNTIME_DIR"] = runtime
        run_cases(args)
    return 0


def run_cases(args: argparse.Namespace) -> None:
    sending, encoding = frame_path_cost()
    print(
        f"frame path: FrameTap.send {sending:.2f} us a frame (any number of pages); "
        f"FrameEncoder.encode {encoding:.1f} us a pushed frame for all pages, on the HTTP loop's thread"
    )
    idle_cpu = None
    kind = "Chromium pages" if args.browser else "WebSocket pages"
    print(
        f"16 sensors at 240 Hz, {args.frames} frames a case, {kind} asking {args.page_rate:g} Hz "
        f"(live_rate_hz {args.live_rate:g}):"
    )
    for pages in (int(p) for p in args.pages.split(",")):
        measured, results, cpu = run_case(pages, args.frames, args.browser, args.live_rate, args.page_rate)
        load = os.getloadavg()[0]
        if not len(measured.latency_ms):
            print(f"{pages} pages: no frame measured (load {load:.1f})", flush=True)
            continue
        late, own = measured.written_late_ms, measured.capd_ms
        line = (
            f"{pages} pages: {summary(measured.latency_ms)}; capd's own median {np.median(own):.3f} ms, "
            f"p99 {np.percentile(own, 99):.3f} ms; written after sampling: median {np.median(late):.3f} ms, "
            f"p99 {np.percentile(late, 99):.3f} ms; daemon CPU {cpu:.1f} %; load {load:.1f}"
        )
        if pages == 0:
            idle_cpu = cpu
        elif idle_cpu is not None:
            line += f" ({(cpu - idle_cpu) / pages:+.1f} % a page)"
        if results:
            fps = [r["fps"] for r in results]
            line += f"; delivered {min(fps):.1f}..{max(fps):.1f} frames/s a page"
            if "skipped" in results[0]:
                line += f" (rig frames between deliveries: {sum(r['skipped'] for r in results)} skipped)"
            line += f"; the pages' own process used {results[0]['clients_cpu_s']:.1f} s of CPU"
            if "drawn_hz" in results[0]:
                line += f", drawn {min(r['drawn_hz'] for r in results):.0f} Hz"
        print(line, flush=True)


if __name__ == "__main__":
    raise SystemExit(main())

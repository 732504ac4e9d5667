"""Added latency of the optical path: the last camera packet of an exposure in → its OSC datagram out.

    python bench/optical_latency.py [--frames N] [--runs N] [--no-fill] [--no-freeze]

Six simulated TrackIR cameras (the studio of ``capd.simulators.trackir``) watch the 41 markers
of ``cmu_85_02.c3d``; their frame transfers are rendered ahead of time. The bench then replays
them at 120 Hz, in one thread, through what ``capd run`` does with them: each camera's driver
decodes its packet (stripes joined into blobs), the optical assembler matches, triangulates and
labels the exposure, the live gap filler fills the occluded markers (the tracker shares it, as
in a rig whose first stage fills gaps; with ``--no-fill`` the tracker steps a filler of its
own), the ring keeps the frame and the OSC output sends it to a loopback socket. The clock
starts just before the last camera's packet of an exposure is decoded (the other five arrived
before it) and stops when the frame's last datagram has been received. Prints median, p99 and
max, and the same for the assembler alone, in wall-clock time and in this thread's CPU time
(which a loaded machine disturbs far less); with ``--runs N``, also the CPU time per frame best
of N replays; and how long the first rig took to build (the compiled kernels' warm-up: their
compilation in a fresh clone, a cache load after). By default the start-up heap is frozen
(``gc.freeze``) first, as a long-running daemon would.
"""

from __future__ import annotations

import argparse
import gc
import socket
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from capd.clock import FakeClock, MonotonicClock
from capd.drivers.lifecycle import DeviceStatus
from capd.drivers.trackir.driver import FAMILY
from capd.frame import Frame
from capd.optical.assembler import OpticalOptions, build, optical_context
from capd.optical.calibration import save_calibration
from capd.outputs.osc import SPEC as OSC
from capd.outputs.osc import OscOptions
from capd.simulators.trackir import RATE_HZ, TrackIRCamera, volume_for
from capd.simulators.volume import Volume
from capd.stages.fill import FillOptions, FillStage, live_filler

SETTLE_FRAMES = 30
DEFAULT_TAKE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d" / "cmu_85_02.c3d"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--frames", type=int, default=800, help="exposures (the take has 810; past it the performer jumps back)"
    )
    parser.add_argument("--runs", type=int, default=1, help="replays, each with a fresh rig; best-of figures over them")
    parser.add_argument("--no-fill", action="store_true", help="leave the gap filler out")
    parser.add_argument("--no-freeze", dest="freeze", action="store_false", help="leave gc.freeze() out")
    args = parser.parse_args()

    volume = volume_for({"take": str(DEFAULT_TAKE)})
    render_clock = FakeClock()
    cameras = [TrackIRCamera(volume, i, render_clock, serial=f"B{i}") for i in range(len(volume.cameras))]
    for camera in cameras:
        camera.prerender()
    packets = [[c.frame_at(round(k * 1e9 / RATE_HZ)) for c in cameras] for k in range(args.frames)]
    runs = [replay(volume, packets, fill=not args.no_fill, freeze=args.freeze) for _ in range(args.runs)]
    for name, column in (("packet in -> OSC out", "total"), ("assembler (match, triangulate, label)", "assembling")):
        report(name, runs[0][column])
        report(f"{name}, CPU", runs[0][f"{column}_cpu"])
        if len(runs) > 1:  # the frames every replay timed (one that came with another is not)
            timed = [dict(zip(r["frame"].tolist(), r[f"{column}_cpu"].tolist(), strict=True)) for r in runs]
            common = sorted(set.intersection(*(set(t) for t in timed)))
            best = np.min([[t[k] for k in common] for t in timed], axis=0)
            report(f"{name}, CPU best of {len(runs)} per frame ({len(common)} frames)", best)
    print(f"41 markers, {len(cameras)} cameras, {RATE_HZ:g} Hz, {len(runs[0]['total'])} frames timed, "
          f"fill {'off' if args.no_fill else 'on'}, gc.freeze {'on' if args.freeze else 'off'}, "
          f"{runs[0]['partial'][0]} partial frames")  # fmt: skip
    # The first build compiles the kernels (or loads them from numba's cache); the next reuse them.
    print(f"rig and stages built in {runs[0]['built'][0] / 1e9:.2f} s (the first time in this process)")


def replay(volume: Volume, packets: list[list[bytes]], *, fill: bool, freeze: bool) -> dict[str, np.ndarray]:
    """One paced replay through a fresh rig: per timed frame, wall and CPU (this thread's) times
    of the whole path and of the assembler, in ns."""
    clock = MonotonicClock()
    drivers = [FAMILY.build(c.name, FAMILY.options(), clock) for c in volume.cameras]
    statuses = [DeviceStatus(c.name, "trackir", "bench") for c in volume.cameras]
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    with tempfile.TemporaryDirectory() as folder:
        calibration = Path(folder) / "studio.toml"
        save_calibration(calibration, volume.cameras)
        devices = [(c.name, [0]) for c in volume.cameras]
        built = time.perf_counter_ns()
        options = OpticalOptions(calibration=str(calibration), start_pose=str(DEFAULT_TAKE))
        context = optical_context(options, "bench", rate_hz=RATE_HZ)
        if fill:  # as capd.rig makes it: the first stage's filler, the tracker predicts from it
            context = replace(context, gap_filler=live_filler(FillOptions(), context))
        assembler = build(options, devices, context)
    stages = [FillStage(FillOptions(), context)] if fill else []
    built = time.perf_counter_ns() - built
    output = OSC.build(OscOptions(destinations=[f"127.0.0.1:{receiver.getsockname()[1]}"]), context)
    output.open()
    receiver.setblocking(False)
    if freeze:
        # What a daemon does once it is set up: move the start-up heap (the take, the rendered
        # packets) out of the collector's way, so a full collection does not stall a frame.
        gc.collect()
        gc.freeze()
    times: dict[str, list[int]] = {"frame": [], "total": [], "assembling": [], "total_cpu": [], "assembling_cpu": []}
    datagrams_per_frame = 0
    period_s = 1.0 / RATE_HZ
    next_s = time.monotonic()
    last = len(drivers) - 1
    try:
        for k, exposure in enumerate(packets):
            next_s += period_s
            now = time.monotonic()
            if next_s > now:
                time.sleep(next_s - now)  # pace the replay at the cameras' rate
            frames: list[Frame] = []
            for i in range(last):
                readings = drivers[i].decode(exposure[i], clock.now_ns(), statuses[i])
                frames += assembler.add(volume.cameras[i].name, readings)
            start = time.perf_counter_ns()
            start_cpu = time.thread_time_ns()
            readings = drivers[last].decode(exposure[last], clock.now_ns(), statuses[last])
            before = time.perf_counter_ns()
            before_cpu = time.thread_time_ns()
            frames += assembler.add(volume.cameras[last].name, readings)
            assembled = time.perf_counter_ns()
            assembled_cpu = time.thread_time_ns()
            for assembled_frame in frames:
                frame = assembled_frame
                context.ring.push(frame)
                for stage in stages:
                    frame = stage.process(frame)
                output.send(frame)
            received = 0
            while True:
                try:
                    receiver.recv(65535)
                    received += 1
                except BlockingIOError:
                    if received >= max(datagrams_per_frame, 1):
                        break
            done = time.perf_counter_ns()
            done_cpu = time.thread_time_ns()
            if k == SETTLE_FRAMES:
                datagrams_per_frame = received
            if k >= SETTLE_FRAMES and len(frames) == 1:
                times["frame"].append(k)
                times["total"].append(done - start)
                times["assembling"].append(assembled - before)
                times["total_cpu"].append(done_cpu - start_cpu)
                times["assembling_cpu"].append(assembled_cpu - before_cpu)
    finally:
        output.close()
        receiver.close()
        if freeze:
            gc.unfreeze()
    result = {name: np.asarray(values) for name, values in times.items()}
    result["partial"] = np.array([assembler.status()["frames_partial"]])
    result["built"] = np.array([built])
    return result


def report(name: str, values_ns: np.ndarray) -> None:
    ms = values_ns / 1e6
    print(f"{name}: median {np.median(ms):.3f} ms, p99 {np.percentile(ms, 99):.3f} ms, max {ms.max():.3f} ms")


if __name__ == "__main__":
    main()

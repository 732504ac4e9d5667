"""CPU that ``capd run`` of the six-camera simulated studio spends per exposure; not a test.

    .venv/bin/python bench/optical_cpu.py [--seconds S] [--warm-up S] [--take PATH] [--profile FILE]

The rig of ``tests/test_optical_rig.py::test_six_cameras_through_capd_run``: six simulated
TrackIR cameras round a C3D take (``cmu_85_02.c3d`` by default), calibrated with the simulator's
own cameras, in one ``capd run`` process with their readers, the optical rig (matching,
triangulation, labelling), the live fill stage and an OSC output to a loopback socket this
bench drains. After ``--warm-up`` seconds of frames (the cameras render their loop of the take
when they start), the process's CPU time (user and system, every thread, from ``/proc``) is
read over ``--seconds``: printed as a share of a core and as milliseconds per exposure (six
cameras at 120 Hz: 720 exposures a second), with the frames that came per second (120 when capd
keeps up). With ``--profile FILE`` py-spy (not a dependency of capd: ``pip install py-spy``)
samples the process over the same window, without pausing it, each thread apart and only while
it holds the GIL (so the compiled kernels, which run without it, are missing), and writes a
flame graph's folded stacks to FILE. Figures taken beside other work say so: the machine's load
average is printed with them.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from capd.optical.calibration import save_calibration
from capd.simulators import trackir
from capd.simulators.volume import TakePaths

DEFAULT_TAKE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d" / "cmu_85_02.c3d"
CAPD = [sys.executable, "-m", "capd"]
FREE_PORTS = ("--http", "127.0.0.1:0", "--control", "127.0.0.1:0")  # beside another capd
CAMERAS = 6
START_TIMEOUT_S = 300.0  # a bound on a rig that never sends; a loaded machine is waited for
TICKS = os.sysconf("SC_CLK_TCK")


def studio_config(folder: Path, take: Path, port: int) -> Path:
    """The test's rig: six cameras round ``take``, their calibration the simulator's cameras."""
    save_calibration(folder / "calibration.toml", trackir.studio(TakePaths.from_c3d(take)))
    lines = [
        '[rig]\nname = "studio"\nkind = "optical"\nsdf = "cmu-41"\n',
        f'[rig.assembler]\ncalibration = "{folder / "calibration.toml"}"\nstart_pose = "{take}"\n',
    ]
    for number in range(1, CAMERAS + 1):
        link = f"sim://trackir?camera={number}&take={take}"
        lines.append(f'[[device]]\nname = "cam{number}"\ndriver = "trackir"\nlink = "{link}"\n')
    lines.append('[[stage]]\nkind = "fill"\n')
    lines.append(f'[[output]]\nkind = "osc"\ndestinations = ["127.0.0.1:{port}"]\n')
    config = folder / "studio.toml"
    config.write_text("\n".join(lines))
    return config


def cpu_seconds(pid: int) -> float:
    """User and system CPU time of process ``pid`` so far, every thread (``/proc/PID/stat``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def drain(sock: socket.socket, seconds: float) -> int:
    """Read datagrams for ``seconds``; how many frame messages came (one bundle starts each frame)."""
    deadline = time.monotonic() + seconds
    frames = 0
    while (left := deadline - time.monotonic()) > 0:
        sock.settimeout(min(left, 0.5))
        try:
            datagram = sock.recv(65536)
        except TimeoutError:
            continue
        frames += datagram.count(b"/capd/studio/frame\0")
    return frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--take", type=Path, default=DEFAULT_TAKE)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--warm-up", type=float, default=10.0, help="seconds of frames before the count starts")
    parser.add_argument("--profile", type=Path, help="py-spy's folded stacks of the measured window to this file")
    args = parser.parse_args()
    spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    if args.profile and not Path(spy).is_file():
        raise SystemExit("--profile needs py-spy (pip install py-spy), which capd does not depend on")
    with tempfile.TemporaryDirectory() as name, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        folder = Path(name)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        sock.bind(("127.0.0.1", 0))
        config = studio_config(folder, args.take.resolve(), sock.getsockname()[1])
        own_lock = {**os.environ, "XDG_RUNTIME_DIR": str(folder)}  # a rig named "studio" may run beside it
        log = folder / "capd-run.log"
        with log.open("w") as err:
            process = subprocess.Popen([*CAPD, "run", *FREE_PORTS, "-c", str(config)], stderr=err, env=own_lock)
            try:
                sock.settimeout(START_TIMEOUT_S)
                try:
                    sock.recv(65536)  # the rig streams
                except TimeoutError:
                    said = log.read_text().strip()[-500:]
                    raise SystemExit(f"no frame from capd run within {START_TIMEOUT_S:.0f} s: {said}") from None
                drain(sock, args.warm_up)
                profiler = None
                if args.profile:
                    record = ["record", "--pid", str(process.pid), "--duration", f"{args.seconds:.0f}", "--rate", "250"]
                    what = ["--threads", "--gil", "--nonblocking", "--format", "raw", "--output", str(args.profile)]
                    profiler = subprocess.Popen([spy, *record, *what], stdout=subprocess.DEVNULL)
                began, began_cpu = time.monotonic(), cpu_seconds(process.pid)
                frames = drain(sock, args.seconds)
                wall, cpu = time.monotonic() - began, cpu_seconds(process.pid) - began_cpu
                if profiler is not None:
                    profiler.wait(timeout=args.seconds + 60)
            finally:
                process.send_signal(signal.SIGTERM)
                process.wait(timeout=30)
        if process.returncode != 0:
            raise SystemExit(f"capd run failed: {log.read_text().strip()[-500:]}")
    exposures = CAMERAS * trackir.RATE_HZ * wall
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(
        f"capd run, {CAMERAS} simulated cameras round {args.take.name} at {trackir.RATE_HZ:g} Hz, over {wall:.1f} s: "
        f"{cpu / wall:.2f} of a core, {1000 * cpu / exposures:.3f} ms CPU per exposure; "
        f"{frames / wall:.1f} frames/s came (load average {load})"
    )


if __name__ == "__main__":
    main()

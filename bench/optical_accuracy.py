"""Optical accuracy on any take: the simulated studio round a C3D take through ``capd run``; not a test.

    .venv/bin/python bench/optical_accuracy.py [--take PATH | --all] [--cameras N] [--sdf NAME]

``--cameras`` simulated TrackIR cameras (six by default) on a circle round the take watch its
markers; ``capd calibrate --simulate trackir --take PATH`` solves their calibration from a
simulated wand wave and L-frame (not the simulator's truth); ``capd run`` runs the optical rig
(matching, triangulation, labelling from the take's first frame, live gap fill) and streams OSC
to a loopback port, which this bench reads. Without ``--sdf`` the rig labels by the take's own
marker set: its first frame is the labelling template and its frames rank the donors, as a
studio's template is built from a static pose and a range of motion; with ``--sdf`` by the SDF.

A take is cut to its physical markers (model outputs and the points a model computed from
markers left out, which no camera sees: ``capd.optical.physical``, told on the take as recorded)
and, when it has gaps, to those it has in every frame, written to a temporary C3D that the studio
and the rig both use; the line printed says how many. One pass through the take, from the
start pose the rig labels from, is scored against the take itself: the RMS error of the
labelled, measured markers seen by two cameras or more (mm), and the share of labels that name
the wrong marker (%). Bounds: ≤ 1 mm, ≤ 0.1 %. ``--all`` runs every C3D in ``../shared/data/c3d``.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pythonosc.osc_packet import OscPacket

from capd.formats.c3d import MarkerData, read_c3d, seen_in_every_frame, write_c3d
from capd.optical.physical import physical_markers
from capd.simulators import trackir
from capd.simulators.studio_frames import NumberedFrames, StudioFrames
from capd.simulators.volume import TakePaths

SHARED_C3D = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d"
DEFAULT_TAKE = SHARED_C3D / "cmu_85_02.c3d"
CAPD = [sys.executable, "-m", "capd"]
FREE_PORTS = ("--http", "127.0.0.1:0", "--control", "127.0.0.1:0")  # beside another capd (8740 is the default)
RECEIVE_BUFFER_BYTES = 8 << 20  # the rig's datagrams kept while this bench is held up (capped by rmem_max)
RUN_TIMEOUT_S = 300.0  # a bound on a rig that never labels; a loaded machine is waited for


def gap_free(take: MarkerData) -> tuple[MarkerData, int]:
    """The physical markers of ``take`` seen in every frame, and how many it has in all. They are
    told from computed points on the take as recorded (``capd.optical.physical``): the cut take
    is written by capd, which gives every measured sample a residual."""
    physical = physical_markers(take)
    markers = take.replace(
        labels=[take.labels[i] for i in physical],
        positions=take.positions[:, physical],
        valid=take.valid[:, physical],
        residual=take.residual[:, physical],
        filled=take.filled[:, physical],
    )
    return seen_in_every_frame(markers), len(physical)


def config_text(folder: Path, take: Path, cameras: int, port: int, sdf: str | None) -> str:
    rig = '[rig]\nname = "studio"\nkind = "optical"\n' + (f'sdf = "{sdf}"\n' if sdf else "")
    lines = [rig, f'[rig.assembler]\ncalibration = "{folder / "calibration.toml"}"\nstart_pose = "{take}"\n']
    for number in range(1, cameras + 1):
        link = f"sim://trackir?camera={number}&cameras={cameras}&take={take}"
        lines.append(f'[[device]]\nname = "cam{number}"\ndriver = "trackir"\nlink = "{link}"\n')
    lines.append('[[stage]]\nkind = "fill"\n')
    lines.append(f'[[output]]\nkind = "osc"\ndestinations = ["127.0.0.1:{port}"]\n')
    return "\n".join(lines)


def receive(sock: socket.socket, keys: list[str], paths: TakePaths, process: subprocess.Popen[str]) -> NumberedFrames:
    """Frames until one whole labelled pass through the take has come (or the bound passed, or
    ``capd run`` ended). The rig has found its labels on a frame of more than half its markers."""
    studio = StudioFrames()
    deadline = time.monotonic() + RUN_TIMEOUT_S
    sock.settimeout(0.5)
    checked = 0
    while time.monotonic() < deadline and process.poll() is None:
        try:
            datagram = sock.recv(65536)
        except TimeoutError:
            continue
        for item in OscPacket(datagram).messages:
            studio.add(item.message.address, list(item.message.params))
        if len(studio.frames) - checked >= 60:
            checked = len(studio.frames)
            found = studio.first_labelled_pass(keys, len(paths.positions), labelled_at_least=len(keys) // 2 + 1)
            if found is not None and found[1]:
                return found[0]
    if process.poll() is not None:
        return []  # its status and log say why
    raise SystemExit(f"no whole labelled pass through the take within {RUN_TIMEOUT_S:.0f} s")


def score(volume_take: Path, cameras: int, picked: NumberedFrames) -> tuple[float, float, int]:
    """RMS error (mm), wrong labels (%) and frames scored."""
    volume = trackir.volume_for({"take": str(volume_take), "cameras": str(cameras)})
    paths = volume.paths
    assert isinstance(paths, TakePaths)
    keys = marker_keys(paths.labels)
    loop = len(paths.positions)
    errors: list[float] = []
    wrong = labelled = 0
    everyone = np.ones(len(keys), dtype=bool)
    for k, markers in picked:
        truth = paths.positions[k % loop]
        exists = paths.valid[k % loop]
        measured = np.array([markers[key][:3] for key in keys])
        valid = np.array([markers[key][3] == 1 and markers[key][4] == 0 for key in keys]) & exists
        twice = np.sum([volume.visible(c, truth, everyone)[2] for c in volume.cameras], axis=0) >= 2
        nearest = np.linalg.norm(measured[:, None] - np.where(exists[:, None], truth, np.inf)[None], axis=2).argmin(1)
        right = nearest == np.arange(len(keys))
        labelled += int(valid.sum())
        wrong += int((valid & ~right).sum())
        good = valid & right & twice
        errors += list(np.linalg.norm(measured[good] - truth[good], axis=1))
    rms_mm = float(np.sqrt(np.mean(np.square(errors)))) * 1000 if errors else float("nan")
    return rms_mm, 100.0 * wrong / max(labelled, 1), len(picked)


def marker_keys(labels: list[str]) -> list[str]:
    """The names the rig gives the markers: labels less a ``Subject:`` prefix, unless that is ambiguous."""
    short = [label.rsplit(":", 1)[-1] for label in labels]
    return short if len(set(short)) == len(short) else list(labels)


def bench(take: Path, cameras: int, sdf: str | None) -> None:
    data = read_c3d(take)
    with tempfile.TemporaryDirectory() as name, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        folder = Path(name)
        cut, markers = gap_free(data)
        used = take
        if cut.marker_count < markers:
            used = folder / take.name
            write_c3d(used, cut)
        if cut.marker_count < 3:
            print(f"{take.name}: {cut.marker_count} markers in every frame; skipped")
            return
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        sock.bind(("127.0.0.1", 0))
        calibrate = [*CAPD, "calibrate", "--simulate", "trackir", "--count", str(cameras), "--take", str(used)]
        done = subprocess.run(
            [*calibrate, "-o", str(folder / "calibration.toml")], capture_output=True, text=True, check=False
        )
        if done.returncode != 0:
            raise SystemExit(f"capd calibrate failed: {done.stderr.strip()}")
        calibrated = done.stdout.strip().splitlines()[-1]
        config = folder / "studio.toml"
        config.write_text(config_text(folder, used, cameras, sock.getsockname()[1], sdf))
        paths = trackir.take_paths(used)
        # stderr to a file, not a pipe nobody reads until the end: a loaded rig's warnings would
        # fill the pipe and hold up the threads that log them.
        log = folder / "capd-run.log"
        with log.open("w") as err:
            # Its rig lock in the temporary folder: a rig named "studio" may run beside it (a test).
            own_lock = {**os.environ, "XDG_RUNTIME_DIR": str(folder)}
            process = subprocess.Popen(
                [*CAPD, "run", *FREE_PORTS, "-c", str(config)], stderr=err, text=True, env=own_lock
            )
            try:
                picked = receive(sock, marker_keys(paths.labels), paths, process)
            finally:
                process.send_signal(signal.SIGTERM)
                process.wait(timeout=30)
        if process.returncode != 0:
            raise SystemExit(f"capd run failed: {log.read_text().strip()[-500:]}")
        rms_mm, wrong_percent, frames = score(used, cameras, picked)
    seen = len(paths.labels)
    which = f"all its {seen} markers" if seen == markers else f"the {seen} of its {markers} markers in every frame"
    labels = f"SDF {sdf}" if sdf else "the take's own marker set"
    print(
        f"{take.name} ({which}, {data.rate_hz:g} Hz; labels by {labels}): {cameras} cameras, {calibrated}; "
        f"{frames} frames scored (one pass); RMS {rms_mm:.3f} mm (bound 1), "
        f"wrong labels {wrong_percent:.3f} % (bound 0.1); machine loaded"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--take", type=Path, default=DEFAULT_TAKE)
    parser.add_argument("--all", action="store_true", help="every C3D in ../shared/data/c3d")
    parser.add_argument("--cameras", type=int, default=6)
    parser.add_argument("--sdf", help="label by this SDF's marker source (default: the take's own markers)")
    args = parser.parse_args()
    for take in sorted(SHARED_C3D.glob("*.c3d")) if args.all else [args.take.resolve()]:
        bench(take, args.cameras, args.sdf)


if __name__ == "__main__":
    main()

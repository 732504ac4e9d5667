"""A simulated TrackIR 5 behind the fake pyusb backend, seeing the virtual volume; starts no thread itself.

The model answers the commands of ``drivers.trackir.protocol`` (status with the firmware
reported as loaded, configuration reload, LEDs, FIFO flush, video on/off) and, while the video is
on, sends one TIR5 frame (8-byte stripes) per exposure. Every camera of a studio exposes on the
same grid of the clock (``k / rate`` seconds), as genlocked cameras do, numbers the frame ``k``
(mod 256) and sees the volume at that instant: each marker is rendered as a Gaussian spot, the
spots are summed, thresholded and cut into runs of lit pixels, so merging, sub-pixel centroids
and sizes come out of the same stripes a real camera sends. ``flood`` adds a field of spurious
spots (sunlight on a floor).

``start(params, clock)`` (``sim://trackir?camera=N&cameras=6&take=PATH``) puts one camera of a
six-camera studio on its own fake USB bus and returns the driver's link to it. The cameras see the
markers of a C3D take (``take=PATH``, hidden behind the body by the ``sdf``'s capsules), or without
one the shipped sample: a rigid body of ``SAMPLE_BODY`` markers swaying at mid-studio, made here
in code, so a simulated studio needs no file at all.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from capd.clock import Clock
from capd.drivers.links.usb import UsbBulkLink
from capd.drivers.trackir import protocol as tir
from capd.errors import ProtocolError
from capd.frame import FloatArray
from capd.optical.camera import Camera, Intrinsics
from capd.optical.counter import COUNTER_ROUND
from capd.simulators import SimulatedDevice
from capd.simulators.exposures import ExposureGrid
from capd.simulators.fakeusb import FakeEndpoint, FakeUsbBackend, FakeUsbDevice
from capd.simulators.volume import CapsuleSet, RigidBodyPath, TakePaths, Volume, ring_of_cameras

PRODUCT = 0x0157
RATE_HZ = 120.0
LENS = Intrinsics(tir.WIDTH, tir.HEIGHT, 660.0, 660.0, 319.5, 239.5, (-0.06, 0.01, 0.0, 0.0, 0.0))
THRESHOLD = 30
# Exposures a camera holds (0.5 s): a held-up camera still sends them, and a host that does not
# read them finds the newest of them, the older ones lost, as from a real camera's frame buffer
# (never seconds-old frames, which would be ambiguous from the 8-bit counter).
BUFFERED_FRAMES = 60
ARRIVAL_MARGIN_FRAMES = 4  # how far before its exposure's instant a frame's arrival may seem to be (rounding)
_PRERENDER_CHUNK_FRAMES = 128  # exposures rendered in one numpy pass
# The shipped sample: five markers on a 0.4 m body (no two symmetric, so a labeller can tell
# them apart) swaying, turning and bobbing about a point 1 m above the studio's middle.
SAMPLE_BODY = np.array([[0.0, 0.0, 0.0], [0.32, 0.0, 0.0], [0.0, 0.24, 0.0], [0.11, 0.09, 0.18], [0.2, 0.3, 0.05]])
SAMPLE_CENTRE = (0.0, 0.0, 1.0)


def sample_paths() -> RigidBodyPath:
    """The marker motion a simulated studio shows when no take is given."""
    return RigidBodyPath(SAMPLE_BODY, SAMPLE_CENTRE, [f"m{i + 1}" for i in range(len(SAMPLE_BODY))])


def studio(paths: TakePaths | RigidBodyPath, count: int = 6) -> list[Camera]:
    """The simulated studio: ``count`` TrackIR cameras on a 4.5 m circle round the markers' middle."""
    middle = paths.positions[paths.valid].mean(axis=0) if isinstance(paths, TakePaths) else np.array(paths.centre)
    return ring_of_cameras(
        count, LENS, centre=(float(middle[0]), float(middle[1]), 1.0), radius_m=4.5, height_m=2.6, aim_height_m=0.9
    )


def render(pixels: FloatArray, sizes: FloatArray, rng: np.random.Generator, noise: float = 2.0) -> tir.StripeTable:
    """The stripes of spots at ``pixels`` (K, 2) with diameters ``sizes`` (K,): intensity summed,
    saturated at 255, thresholded, cut into runs per line (ordered by line, then column)."""
    return render_frames([pixels], [sizes], rng, noise)[0]


def render_frames(
    pixels: Sequence[FloatArray], sizes: Sequence[FloatArray], rng: np.random.Generator, noise: float = 2.0
) -> list[tir.StripeTable]:
    """``render`` for many exposures at once (one numpy pass over all their spots), each exposure's
    spots at ``pixels[i]`` with diameters ``sizes[i]``."""
    area = tir.WIDTH * tir.HEIGHT
    counts = [len(p) for p in pixels]
    if sum(counts) == 0:
        return [np.zeros((0, 5), dtype=np.int64) for _ in pixels]
    exposure = np.repeat(np.arange(len(pixels)), counts)
    spots = np.concatenate([p for p in pixels if len(p)])
    sigma = np.maximum(np.concatenate([s for s in sizes if len(s)]) / 2.5, 0.7)
    reach = int(np.ceil(3.0 * sigma.max()))
    window = np.arange(-reach, reach + 1)
    corner = np.round(spots).astype(np.int64)
    xs = corner[:, 0, None, None] + window[None, None, :]  # (K, 1, W)
    ys = corner[:, 1, None, None] + window[None, :, None]  # (K, W, 1)
    spread = 2.0 * sigma[:, None, None] ** 2
    values = 255.0 * np.exp(-((xs - spots[:, 0, None, None]) ** 2 + (ys - spots[:, 1, None, None]) ** 2) / spread)
    x = np.broadcast_to(xs, values.shape).ravel()
    y = np.broadcast_to(ys, values.shape).ravel()
    on_sensor = (x >= 0) & (x < tir.WIDTH) & (y >= 0) & (y < tir.HEIGHT)
    # One index over every exposure's sensor: exposure, then line, then column.
    index = (np.broadcast_to(exposure[:, None, None], values.shape).ravel() * area + y * tir.WIDTH + x)[on_sensor]
    unique, inverse = np.unique(index, return_inverse=True)
    intensity = np.bincount(inverse, weights=values.ravel()[on_sensor])
    intensity = np.minimum(np.floor(intensity + rng.normal(0.0, noise, len(intensity))), 255.0)
    lit = intensity >= THRESHOLD
    unique, weight = unique[lit], intensity[lit].astype(np.int64)
    if len(unique) == 0:
        return [np.zeros((0, 5), dtype=np.int64) for _ in pixels]
    # Runs of consecutive lit pixels on one line (a run never wraps onto the next line, nor
    # onto the next exposure, whose index starts on a line of its own).
    starts = np.flatnonzero(np.r_[True, (np.diff(unique) != 1) | (unique[1:] % tir.WIDTH == 0)])
    first = unique[starts]
    lengths = np.diff(np.r_[starts, len(unique)])
    offsets = np.arange(len(unique)) - np.repeat(starts, lengths)
    sums = np.add.reduceat(weight, starts)
    x_sums = np.add.reduceat(offsets * weight, starts)
    exposures, place = np.divmod(first, area)
    lines, columns = np.divmod(place, tir.WIDTH)
    table = np.stack([lines, columns, columns + lengths - 1, x_sums, sums], axis=1).astype(np.int64)
    bounds = np.searchsorted(exposures, np.arange(len(pixels) + 1))
    return [table[bounds[i] : bounds[i + 1]] for i in range(len(pixels))]


class TrackIRCamera(FakeUsbDevice):
    """One TrackIR 5 on the fake USB bus: the camera's half of the protocol."""

    def __init__(self, volume: Volume, camera_index: int, clock: Clock, *, serial: str, flood: int = 0) -> None:
        super().__init__(
            vendor=tir.VENDOR,
            product=PRODUCT,
            endpoints=(FakeEndpoint(tir.EP_IN, max_packet=512), FakeEndpoint(tir.EP_OUT_TIR4_TIR5)),
            serial=serial,
            manufacturer="NaturalPoint",
            product_name="TrackIR 5",
        )
        self.volume = volume
        self.camera_index = camera_index
        self.clock = clock
        self.flood = flood
        self.video = False
        self.leds = 0
        self.config_state = tir.CONFIG_NEEDS_RELOAD  # as after power-up: the host must reload it
        self.frames_sent = 0
        self.frames_dropped = 0  # unread by the host when the buffer was full
        self.rng = np.random.default_rng(volume.seed + 1000 + camera_index)
        self.exposures = ExposureGrid(clock, RATE_HZ, backlog=BUFFERED_FRAMES)
        self._encoded: list[bytes] = []  # one loop of the take's transfers, numbered 0 (``prerender``)
        self._lock = threading.Lock()

    def on_write(self, endpoint: int, data: bytes) -> None:
        try:
            command = tir.decode_command(data)
        except ProtocolError:
            return  # a real camera ignores what it cannot parse
        with self._lock:
            if command.code == tir.GET_STATUS[0]:
                self.send(tir.EP_IN, tir.encode_status(tir.Status(True, 0x5A3C, self.config_state)))
            elif command.code == tir.CONFIG_RELOAD[0]:
                self.config_state = tir.CONFIG_READY
            elif command.code == 0x14:
                self.video = command.args == b"\x00"
            elif command.code == tir.CAMERA_STOP[0]:
                self.video = False
            elif command.code == 0x10:
                leds, mask = command.args
                self.leds = (self.leds & ~mask) | (leds & mask)

    def plug(self) -> None:
        super().plug()
        with self._lock:
            self.video = False
            self.config_state = tir.CONFIG_NEEDS_RELOAD

    def stripes_at(self, t_ns: int) -> tir.StripeTable:
        """The stripes of the exposure at ``t_ns`` (the volume's time is the clock's), rendered now."""
        blobs = self.volume.observe(self.camera_index, t_ns / 1e9)
        pixels, sizes = blobs.pixels, blobs.sizes
        if self.flood:
            spurious = self.rng.uniform([0.0, 0.0], [tir.WIDTH, tir.HEIGHT], size=(self.flood, 2))
            pixels = np.concatenate([pixels, spurious])
            sizes = np.concatenate([sizes, np.full(self.flood, 2.0)])
        return render(pixels, sizes, self.rng)

    def prerender(self) -> None:
        """Render and encode one loop of the take ahead, so serving in real time costs only
        numbering each transfer (a looping take then shows the same sensor noise on every loop).
        A camera flooded with spurious spots draws them afresh on every exposure instead."""
        paths = self.volume.paths
        if not isinstance(paths, TakePaths) or paths.rate_hz != RATE_HZ or self.flood:
            return
        frames = len(paths.positions)
        encoded: list[bytes] = []
        for start in range(0, frames, _PRERENDER_CHUNK_FRAMES):
            part = slice(start, start + _PRERENDER_CHUNK_FRAMES)
            views = self.volume.observe_frames(self.camera_index, paths.positions[part], paths.valid[part])
            tables = render_frames([v.pixels for v in views], [v.sizes for v in views], self.rng)
            encoded += [tir.encode_frame(tir.Frame(0, tir.SUBTYPE_STRIPES8, table)) for table in tables]
        self._encoded = encoded

    def frame_at(self, t_ns: int) -> bytes:
        """The transfer of the exposure at ``t_ns``."""
        # Genlocked cameras share the frame counter: the exposure's number on the clock's grid.
        index = round(t_ns * RATE_HZ / 1e9)
        counter = index % COUNTER_ROUND
        if self._encoded:
            return tir.with_counter(self._encoded[index % len(self._encoded)], counter)
        return tir.encode_frame(tir.Frame(counter, tir.SUBTYPE_STRIPES8, self.stripes_at(t_ns)))

    def serve_once(self, stop: threading.Event | None = None) -> None:
        """Wait for the next exposure on the clock's grid and send it if the video is on."""
        exposure = self.exposures.wait_next(stop)
        if exposure is None:
            return
        with self._lock:
            streaming = self.video and self.plugged
        if streaming:
            self.frames_dropped += self.send(tir.EP_IN, self.frame_at(exposure), keep=BUFFERED_FRAMES)
            self.frames_sent += 1

    def serve(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set (the pipeline runs this on a thread of its own)."""
        while not stop.is_set():
            self.serve_once(stop)

    def has_output(self) -> bool:
        return self.pending(tir.EP_IN) > 0


def take_paths(take: str | Path) -> TakePaths:
    """What the simulated cameras see of a C3D take: its markers (model outputs left out), looping
    at the cameras' rate (resampled when the take has another)."""
    return TakePaths.from_c3d(take).resampled(RATE_HZ)


def exposure_numbers(arrivals_ns: Sequence[int], device_times_ns: Sequence[int]) -> npt.NDArray[np.int64]:
    """Which exposure of the simulated studio each of a rig's frames was made of, from the frames'
    raw arrival (host) times and device times (ns): its number on the cameras' grid of the
    monotonic clock, exposure ``k`` at ``k / RATE_HZ`` s (as ``frame_at`` numbers it). The device
    time carries the cameras' 8-bit counter, unwrapped by the rig: the number but for a whole
    number of rounds of the counter, the same for every frame. An arrival is never before its
    exposure and on a loaded host up to a second or more after it: the round is the one that puts
    the exposure at or before the arrival (less a margin for rounding), by the frames' majority,
    so a frame held up for longer than a round cannot sway it. (The nearest round is wrong once a
    rig runs more than half a round, 1.07 s, behind.)"""
    arrived = np.asarray(arrivals_ns, dtype=np.float64) * RATE_HZ / 1e9
    counted = np.round(np.asarray(device_times_ns, dtype=np.float64) * RATE_HZ / 1e9).astype(np.int64)
    if len(counted) == 0:
        return counted
    rounds = int(np.median(np.floor((arrived - counted + ARRIVAL_MARGIN_FRAMES) / COUNTER_ROUND)))
    return counted + COUNTER_ROUND * rounds


def volume_for(params: Mapping[str, str]) -> Volume:
    """The studio volume a ``sim://trackir`` URL describes (take, cameras, noise, seed). The body
    hides markers behind the ``sdf``'s capsules (cmu-41 by default) where the SDF names the
    take's markers; a take of another marker set is seen without a body."""
    count = int(params.get("cameras", "6"))
    take = params.get("take")
    if take is None:
        sample = sample_paths()
        return Volume(sample, studio(sample, count), None, noise_px=0.0, merge=False, seed=int(params.get("seed", "0")))
    paths = take_paths(take)
    cameras = studio(paths, count)
    first = int(np.argmax(paths.valid.all(axis=1))) if paths.valid.all(axis=1).any() else 0
    capsules = CapsuleSet.from_sdf(params.get("sdf", "cmu-41"), paths.labels, paths.positions[first])
    return Volume(
        paths,
        cameras,
        capsules if len(capsules.radii) else None,
        noise_px=0.0,  # the rendered spots and the sensor noise make the centroid error
        dropout=float(params.get("dropout", "0.0")),
        merge=False,  # overlapping spots merge in the rendering itself
        seed=int(params.get("seed", "0")),
    )


def start(params: Mapping[str, str], clock: Clock) -> SimulatedDevice:
    """One camera of a simulated studio (``camera`` = 1..``cameras``) on a fake USB bus."""
    index = int(params.get("camera", "1")) - 1
    volume = volume_for(params)
    if not 0 <= index < len(volume.cameras):
        raise ValueError(f"camera must be 1-{len(volume.cameras)}")
    device = TrackIRCamera(volume, index, clock, serial=f"SIM{index + 1:04d}", flood=int(params.get("flood", "0")))
    if params.get("prerender", "1") in ("1", "true", "yes"):
        device.prerender()
    backend = FakeUsbBackend([device])
    link = UsbBulkLink(
        tir.VENDOR, PRODUCT, ep_in=tir.EP_IN, ep_out=tir.EP_OUT_TIR4_TIR5, serial=device.serial, backend=backend
    )
    return SimulatedDevice(link=link, serve=device.serve, close=device.unplug, unit=device)

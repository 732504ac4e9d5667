"""The live view's feed: the newest frame pushed to every connected page, never queued; no page code.

While at least one page is connected, a ``FrameTap`` rides the pipeline as an output: ``send``
keeps a reference to the newest frame and, only when the feed is waiting for one, wakes the
feed's asyncio loop. The feed encodes a frame once (``encode_frame``) and writes it to each page
that has acknowledged the previous one, at most ``rate_hz`` times a second: a page that draws
slower than the rig gets fewer frames, each the newest, and at most one frame is ever in flight
to it. Status (devices, outputs, latency) goes to every page four times a second.

A frame message is little-endian float64: ``seq, t_host_s, latency_ms, N, K, J``, then per
channel ``x y z qx qy qz qw valid filled`` (N × 9), per unlabelled point ``x y z`` (K × 3), per
joint ``x y z valid`` (J × 4).
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import tornado.web
import tornado.websocket

from capd.clock import Clock
from capd.errors import CapdError
from capd.frame import Frame, RigLayout
from capd.skeleton import Skeleton, load_sdf

if TYPE_CHECKING:
    from capd.control import ControlCounters, Controller

log = logging.getLogger("capd.web")

STATUS_PERIOD_S = 0.25
_HEADER = 6


def encode_frame(frame: Frame, latency_ns: int) -> bytes:
    """One frame as the page reads it (the layout in this module's docstring)."""
    count = len(frame.valid)
    unlabelled = frame.unlabelled if frame.unlabelled is not None else np.zeros((0, 3))
    joints = frame.joints
    joint_count = 0 if joints is None else len(joints.names)
    header = np.array(
        [
            frame.seq,
            frame.t_host_ns / 1e9,
            latency_ns / 1e6 if latency_ns >= 0 else -1.0,
            count,
            len(unlabelled),
            joint_count,
        ]
    )
    channels = np.empty((count, 9))
    channels[:, 0:3] = frame.positions
    channels[:, 3:7] = frame.rotations
    channels[:, 7] = frame.valid
    channels[:, 8] = frame.filled
    parts = [header, channels.ravel(), np.asarray(unlabelled, dtype=np.float64).ravel()]
    if joints is not None:
        joint_block = np.empty((joint_count, 4))
        joint_block[:, 0:3] = joints.positions
        joint_block[:, 3] = joints.valid
        parts.append(joint_block.ravel())
    return np.concatenate(parts).astype("<f8").tobytes()


def sensor_links(layout: RigLayout, skeleton: Skeleton) -> list[tuple[int, int]]:
    """Lines between channels that ride joints of one skeleton: each mapped joint to its nearest
    mapped ancestor (a hip sensor to a head sensor when nothing between them carries one)."""
    try:
        channels = skeleton.source(kind="sensors").channels
    except KeyError:
        return []
    index = {name: i for i, name in enumerate(layout.names)}
    by_joint = {joint: index[name] for name, joint in channels.items() if name in index}
    links = []
    for joint, channel in by_joint.items():
        parent = skeleton.joints[joint].parent if joint in skeleton.joints else None
        while parent is not None and parent not in by_joint:
            parent = skeleton.joints[parent].parent
        if parent is not None:
            links.append((channel, by_joint[parent]))
    return links


def sdf_in_use(controller: Controller) -> str | None:
    """The SDF the running rig's stages or outputs name (``sdf``, ``sensors``), first found."""
    config = controller.pipeline.config
    for options in [s.options for s in config.stages] + [o.options for o in config.outputs]:
        for key in ("sdf", "sensors"):
            value = getattr(options, key, None)
            if isinstance(value, str) and value:
                return value
    return None


def sdf_graph(name: str) -> dict[str, Any]:
    """An SDF's joints as a tree for the page's skeleton graph, with which rig channel rides each."""
    skeleton = load_sdf(name)
    riders: dict[str, list[str]] = {}
    for source in skeleton.sources.values():
        for channel, joint in source.channels.items():
            riders.setdefault(joint, []).append(channel)
    return {
        "sdf": skeleton.name,
        "path": skeleton.path,
        "names": skeleton.joint_names,
        "parents": skeleton.parent_indices(),
        "channels": [riders.get(j, []) for j in skeleton.joint_names],
    }


class FrameTap:
    """An output that keeps the newest frame for the feed; costs a reference and a clock read."""

    name = "monitor"

    def __init__(self, clock: Clock, wake: Callable[[], None]) -> None:
        self.clock = clock
        self.wake = wake
        self.latest: tuple[Frame, int] | None = None
        self.armed = True  # the feed waits for a frame: the next ``send`` wakes it ...
        self.not_before_ns = 0  # ... if it comes this late (the feed's rate cap)
        self.frames = 0

    def open(self) -> None:
        return None

    def send(self, frame: Frame) -> None:
        now = self.clock.now_ns()
        self.latest = (frame, now - frame.t_last_byte_ns if frame.t_last_byte_ns is not None else -1)
        self.frames += 1
        if self.armed and now >= self.not_before_ns:
            self.armed = False
            self.wake()

    def worker(self) -> None:
        return None

    def status(self) -> dict[str, Any]:
        return {"name": self.name, "kind": "monitor", "frames": self.frames}

    def close(self) -> None:
        return None


class LiveFeed:
    """The pages connected to ``/live`` and the task that feeds them."""

    def __init__(self, controller: Controller, rate_hz: float) -> None:
        self.controller = controller
        self.period_s = 1.0 / rate_hz
        self.clients: set[LiveSocket] = set()
        self.tap: FrameTap | None = None
        self.frames_pushed = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._event: asyncio.Event | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._status_at = 0.0

    @property
    def client_count(self) -> int:
        return len(self.clients)

    def layout_message(self) -> dict[str, Any]:
        pipeline = self.controller.pipeline
        layout = pipeline.layout
        sdf = sdf_in_use(self.controller)
        links: list[tuple[int, int]] = []
        if sdf is not None:
            try:
                links = sensor_links(layout, load_sdf(sdf))
            except CapdError as exc:
                log.warning("monitor: cannot read the SDF %s for the live view's links: %s", sdf, exc)
        return {
            "type": "layout",
            "rig": layout.name,
            "sdf": sdf,
            "channels": [{"name": c.name, "kind": c.kind.value, "device": c.device} for c in layout.channels],
            "links": links,
            "rate_limit_hz": 1.0 / self.period_s,
        }

    # -------------------------------------------------------------------- on the loop's thread

    def start(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._event = asyncio.Event()
        self._tasks = [loop.create_task(self._push_frames()), loop.create_task(self._push_status())]

    def stop(self) -> None:
        for task in self._tasks:
            task.cancel()
        self._tasks = []
        for client in list(self.clients):
            client.close(1001, "capd is stopping")
        self.clients.clear()
        self._detach()

    def add(self, client: LiveSocket) -> None:
        self.clients.add(client)
        if self.tap is None and self._loop is not None:
            loop, event = self._loop, self._event
            assert event is not None

            def wake() -> None:
                loop.call_soon_threadsafe(event.set)

            tap = FrameTap(self.controller.pipeline.clock, wake)
            self.controller.pipeline.attach_output(tap)
            self.tap = tap

    def arm(self) -> None:
        """A page is ready for a frame: the next one the rig makes wakes the feed."""
        if self.tap is not None:
            self.tap.armed = True

    def remove(self, client: LiveSocket) -> None:
        self.clients.discard(client)
        if not self.clients:
            self._detach()

    def _detach(self) -> None:
        tap, self.tap = self.tap, None
        pipeline = self.controller.pipeline
        # A stopping pipeline closes every output itself and has forgotten attached ones.
        if tap is not None and not pipeline.stop_event.is_set():
            pipeline.detach_output(tap)

    async def _push_frames(self) -> None:
        """Send the newest frame to the pages ready for one, right after the frame path made it
        (the reader thread is then back waiting for bytes, so this work does not hold up a frame),
        and the status when it is due, in the same gap."""
        event = self._event
        loop = self._loop
        assert event is not None and loop is not None
        # The cap with a little slack, so the rig's jitter does not halve the rate it allows.
        spacing = self.period_s - min(0.001, self.period_s / 4)
        next_send = 0.0
        while True:
            event.clear()
            tap = self.tap
            if tap is not None:  # woken by the first frame that can go out: none while no page is ready
                tap.not_before_ns = tap.clock.now_ns() + int(max(0.0, next_send - loop.time()) * 1e9)
                tap.armed = any(c.ready for c in self.clients)
            await event.wait()
            now = loop.time()
            if now - self._status_at >= STATUS_PERIOD_S:
                self._send_status()
            tap = self.tap
            if tap is None or tap.latest is None or now < next_send:
                continue
            frame, latency = tap.latest
            due = [c for c in self.clients if c.ready and c.last_frame is not frame]
            if not due:
                continue
            data = encode_frame(frame, latency)
            for client in due:
                client.send_frame(frame, data)
            self.frames_pushed += len(due)
            next_send = now + spacing

    async def _push_status(self) -> None:
        """The status for pages while no frame comes (a device that went silent)."""
        loop = self._loop
        assert loop is not None
        while True:
            await asyncio.sleep(STATUS_PERIOD_S)
            if loop.time() - self._status_at >= 2 * STATUS_PERIOD_S:
                self._send_status()

    def _send_status(self) -> None:
        assert self._loop is not None
        self._status_at = self._loop.time()
        if not self.clients:
            return
        text = json.dumps({"type": "status", "data": self.controller.status().data}, default=str)
        for client in list(self.clients):
            client.send_status(text)


class Guard(Protocol):
    """The listener's checks, as the live socket uses them (``capd.control.http.HttpApi``)."""

    counters: ControlCounters

    def host_refusal(self, handler: tornado.web.RequestHandler) -> str | None: ...

    def token_given(self, handler: tornado.web.RequestHandler, *, query: bool = False) -> bool: ...

    def refuse(self, handler: tornado.web.RequestHandler, code: int, text: str) -> None: ...


class LiveSocket(tornado.websocket.WebSocketHandler):
    """``/live``: one page's WebSocket; it answers ``ack`` to each frame it has taken."""

    feed: LiveFeed
    guard: Guard

    def initialize(self, feed: LiveFeed, guard: Guard) -> None:
        self.feed = feed
        self.guard = guard
        self.ready = False
        self.last_frame: Frame | None = None
        self._status_write: asyncio.Future[None] | None = None

    def prepare(self) -> None:
        refusal = self.guard.host_refusal(self)
        if refusal is None and not self.guard.token_given(self, query=True):
            refusal = "the live view needs the API's token (?token=...)"
        if refusal is not None:
            self.guard.refuse(self, 403, refusal)

    def check_origin(self, origin: str) -> bool:
        if origin == f"http://{self.request.host}":
            return True
        self.guard.counters.refused += 1
        self.guard.counters.last_refused_from = self.request.remote_ip
        return False

    def open(self, *args: str, **kwargs: str) -> None:
        self.feed.add(self)
        self.write_message(json.dumps(self.feed.layout_message()))
        self.ready = True
        self.feed.arm()

    def on_message(self, message: str | bytes) -> None:
        if message == "ack":
            self.ready = True  # the next frame the rig makes goes to this page
            self.feed.arm()

    def on_close(self) -> None:
        self.feed.remove(self)

    def send_frame(self, frame: Frame, data: bytes) -> None:
        self.ready = False
        self.last_frame = frame
        try:
            self.write_message(data, binary=True)
        except tornado.websocket.WebSocketClosedError:
            self.feed.remove(self)

    def send_status(self, text: str) -> None:
        pending = self._status_write
        if pending is not None and not pending.done():
            return  # the page has not taken the last one: skip rather than queue
        try:
            self._status_write = self.write_message(text)
        except tornado.websocket.WebSocketClosedError:
            self.feed.remove(self)

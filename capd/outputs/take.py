"""The recording output (kind ``take``): frames and raw device bytes into a take file; no file format.

``send`` and ``raw`` only put items on a bounded queue and never block (a full queue is counted
in ``status`` as ``dropped``, never silent); ``worker`` is the loop, run by the pipeline on a
thread of its own, that writes each batch as chunks the moment it arrives and fsyncs every
``fsync_interval_s``. A write that fails (disk full, file size limit) stops the recording with an
error in ``status`` and the log; the take is left valid up to its last whole chunk and the live
outputs are not affected. ``close`` (after the worker has returned) writes the index and renames
``NAME.take.part`` to ``NAME.take``.

Options (an ``[[output]]`` table with ``kind = "take"``): ``folder`` (default
``$XDG_DATA_HOME/capd/takes``, else ``~/.local/share/capd/takes``), ``name`` (may use ``{date}``
and ``{time}``, local wall clock), ``fsync_interval_s``, ``sync_interval_s``, ``queue_frames``,
``raw`` (keep the devices' raw bytes).
"""

from __future__ import annotations

import errno
import logging
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from capd.clock import Clock
from capd.errors import OutputError, Problem
from capd.frame import Frame, RigLayout
from capd.outputs import OutputSpec
from capd.rig_context import RigContext
from capd.takes.model import RawRecord, TakeHeader
from capd.takes.writer import RecordingTake, default_takes_folder

log = logging.getLogger("capd.take")

_BATCH = 256  # items written per wake-up at most, so fsync stays on time under load
_POLL_S = 0.05


@dataclass(frozen=True)
class TakeOptions:
    folder: str = ""
    name: str = "take-{date}-{time}"
    fsync_interval_s: float = 0.25
    sync_interval_s: float = 0.25
    queue_frames: int = 4096
    raw: bool = True

    def check(self) -> list[Problem]:
        problems = []
        if self.fsync_interval_s <= 0:
            problems.append(Problem("fsync_interval_s", "must be more than 0"))
        if self.sync_interval_s <= 0:
            problems.append(Problem("sync_interval_s", "must be more than 0"))
        if self.queue_frames < 1:
            problems.append(Problem("queue_frames", "must be at least 1"))
        return problems


def _describe_write_error(error: OSError) -> str:
    if error.errno in (errno.ENOSPC, errno.EDQUOT):
        return "the disk is full"
    if error.errno == errno.EFBIG:
        return "the file size limit was reached"
    return error.strerror or str(error)


class TakeOutput:
    """Records one rig's frames into a take in a takes folder."""

    def __init__(
        self,
        options: TakeOptions,
        layout: RigLayout,
        clock: Clock,
        *,
        rate_hz: float | None = None,
        sdf: str | None = None,
    ) -> None:
        self.name = "take"
        self.options = options
        self.layout = layout
        self.clock = clock
        self.accepts_raw = options.raw
        self.folder = Path(options.folder).expanduser() if options.folder else default_takes_folder()
        self._queue: queue.Queue[Frame | RawRecord] = queue.Queue(maxsize=options.queue_frames)
        self._take: RecordingTake | None = None
        self._closed_take: RecordingTake | None = None  # kept for the counters in ``status``
        self._devices: list[dict[str, Any]] = sorted(
            ({"name": d} for d in {c.device for c in layout.channels}), key=lambda d: d["name"]
        )
        self._rate_hz = rate_hz
        self._sdf = sdf
        self._lock = threading.RLock()
        self.recording = False
        self.path: Path | None = None
        self.error: str | None = None
        self.dropped = 0
        self._dropping = False
        self.not_recorded = 0
        self.fsyncs = 0
        self._last_fsync_ns = 0

    def describe(self, devices: list[dict[str, Any]]) -> None:
        """The rig's devices and their settings, for the header; call before ``open``."""
        self._devices = devices

    def _take_name(self) -> str:
        moment = datetime.fromtimestamp(self.clock.wall_ns() / 1e9)
        try:
            return self.options.name.format(date=moment.strftime("%Y%m%d"), time=moment.strftime("%H%M%S"))
        except (KeyError, IndexError, ValueError) as error:
            raise OutputError(f"take name {self.options.name!r}: only {{date}} and {{time}} may be used") from error

    def open(self) -> None:
        header = TakeHeader(
            layout=self.layout,
            rate_hz=self._rate_hz,
            host_start_ns=self.clock.now_ns(),
            wall_start_ns=self.clock.wall_ns(),
            devices=self._devices,
            sdf=self._sdf,
        )
        self._take = RecordingTake(self.folder, self._take_name(), header, self.options.sync_interval_s)
        self.path = self._take.part_path
        self._last_fsync_ns = self.clock.now_ns()
        self.recording = True
        log.info("recording into %s", self.path)

    def _enqueue(self, item: Frame | RawRecord) -> None:
        if not self.recording:
            self.not_recorded += 1
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            if not self._dropping:
                log.warning("take queue full (the disk is too slow): dropping until it drains")
            self._dropping = True
            self.dropped += 1
        else:
            self._dropping = False

    def send(self, frame: Frame) -> None:
        self._enqueue(frame)

    def raw(self, device: str, t_host_ns: int, data: bytes) -> None:
        self._enqueue(RawRecord(device, t_host_ns, data))

    def worker(self) -> Callable[[threading.Event], None]:
        return self.loop

    def loop(self, stop: threading.Event) -> None:
        """Write queued items until ``stop`` is set, then write what is still queued."""
        while not stop.is_set():
            self._write_batch(_POLL_S)
        while self._write_batch(0.0):
            pass

    def _write_batch(self, wait_s: float) -> bool:
        """Write up to one batch; return whether anything was taken off the queue."""
        items: list[Frame | RawRecord] = []
        try:
            items.append(self._queue.get(timeout=wait_s) if wait_s > 0 else self._queue.get_nowait())
            while len(items) < _BATCH:
                items.append(self._queue.get_nowait())
        except queue.Empty:
            pass
        with self._lock:
            if self._take is None:
                return bool(items)
            if items and self.recording:
                self._write(items)
            if self.recording and self.clock.now_ns() - self._last_fsync_ns >= self.options.fsync_interval_s * 1e9:
                self._fsync()
        return bool(items)

    def _write(self, items: list[Frame | RawRecord]) -> None:
        take = self._take
        assert take is not None
        frames: list[Frame] = []
        try:
            for item in items:
                if isinstance(item, RawRecord):
                    if frames:
                        take.file.write_frames(frames)
                        frames = []
                    take.file.write_raw(item)
                else:
                    frames.append(item)
            if frames:
                take.file.write_frames(frames)
        except OSError as error:
            self._stop_recording(error)

    def _fsync(self) -> None:
        take = self._take
        assert take is not None
        try:
            take.file.sync_to_disk()
        except OSError as error:
            self._stop_recording(error)
            return
        self.fsyncs += 1
        self._last_fsync_ns = self.clock.now_ns()

    def _stop_recording(self, error: OSError) -> None:
        take = self._take
        assert take is not None
        self.recording = False
        self.error = f"recording stopped: {take.part_path}: {_describe_write_error(error)}"
        log.error("%s; the take is kept up to frame %d", self.error, take.file.frames_written)

    def status(self) -> dict[str, Any]:
        take = self._take or self._closed_take
        return {
            "name": self.name,
            "kind": "take",
            "recording": self.recording,
            "path": None if self.path is None else str(self.path),
            "frames": 0 if take is None else take.file.frames_written,
            "raw_records": 0 if take is None else take.file.raw_written,
            "bytes": 0 if take is None else take.file.offset,
            "queued": self._queue.qsize(),
            "dropped": self.dropped,
            "not_recorded": self.not_recorded,
            "fsyncs": self.fsyncs,
            "error": self.error,
        }

    def close(self) -> None:
        """Write what is still queued, then index and rename; safe to call twice.

        If a write failed earlier, closing properly is tried once more (space may have been
        freed); when that fails too the ``.part`` file stays, valid up to its last whole chunk.
        """
        with self._lock:
            take = self._take
            if take is None:
                return
            while self._write_batch(0.0):
                pass
            self._take = None
            self._closed_take = take
            self.recording = False
            try:
                self.path = take.finish()
            except OSError as error:
                if self.error is None:
                    self.error = f"closing {take.part_path}: {_describe_write_error(error)}"
                take.abandon()
                log.error(
                    "%s stays as .part, valid up to frame %d (capd takes recover repairs it)",
                    take.part_path,
                    take.file.frames_written,
                )
                return
            log.info("take written: %s (%d frames)", self.path, take.file.frames_written)


def build(options: TakeOptions, context: RigContext) -> TakeOutput:
    """A take of the rig ``context`` describes (its header records the rig's rate and SDF)."""
    return TakeOutput(options, context.layout, context.clock, rate_hz=context.rate_hz, sdf=context.sdf)


SPEC = OutputSpec(kind="take", options=TakeOptions, build=build)

"""Replay: a take (or a C3D, BVH or ASF/AMC file) as a live frame source at its recorded timing;
no pipeline here (the pipeline runs ``run`` on a thread of its own and feeds what it emits on).

Frames go out on an absolute schedule: frame ``i`` is due at ``start + (t_i - t_from) / speed``
on the injected clock, computed from the recording, never by adding waits up, so timing does
not drift over a long take. Each emitted frame carries its due time as ``t_host_ns`` (it stands
for a frame arriving now) and a running ``seq`` across loops. ``--from`` seeks through the take's
index to the sync point before it, then skips the few frames before the exact time; other files
are read whole into memory first (they are exports, not hour-long recordings).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

from capd.clock import Clock
from capd.errors import UsageError
from capd.formats.convert import ConvertOptions, file_format, load
from capd.frame import Frame, RigLayout
from capd.takes.model import TakeData
from capd.takes.reader import TakeReader


class ReplaySource:
    """Plays a recorded file as a rig: ``layout`` and ``run(stop, emit)``."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        clock: Clock,
        *,
        speed: float = 1.0,
        loop: bool = False,
        start_s: float | None = None,
        end_s: float | None = None,
        options: ConvertOptions | None = None,
    ) -> None:
        if speed <= 0:
            raise UsageError(f"--speed {speed:g}: must be more than 0")
        if start_s is not None and end_s is not None and end_s <= start_s:
            raise UsageError(f"--to {end_s:g} must be after --from {start_s:g}")
        self.path = Path(path)
        self.clock = clock
        self.speed = speed
        self.loop = loop
        self._reader: TakeReader | None = None
        self._data: TakeData | None = None
        if file_format(path) == "take":
            self._reader = TakeReader(path)
            header = self._reader.header
            first = self._reader.t_first_ns
            last = self._reader.t_last_ns
            count = self._reader.frame_count
        else:
            self._data = load(path, options)
            header = self._data.header
            times = self._data.frames.t_host_ns
            first = int(times[0]) if len(times) else None
            last = int(times[-1]) if len(times) else None
            count = len(times)
        self.layout: RigLayout = header.layout
        self.rate_hz = header.rate_hz
        if first is None or last is None:
            self.close()
            raise UsageError(f"{path}: has no frames to replay")
        self.t_first_ns = first
        self.start_ns = first if start_s is None else first + round(start_s * 1e9)
        self.end_ns = last if end_s is None else min(last, first + round(end_s * 1e9))
        if self.start_ns > last:
            self.close()
            raise UsageError(f"--from {start_s:g}: the take is only {(last - first) / 1e9:.3f} s long")
        if self.rate_hz:
            frame_ns = round(1e9 / self.rate_hz)
        else:  # a live recording that did not state its rate: its mean frame period
            frame_ns = (last - first) // (count - 1) if count > 1 else 0
        self.pass_ns = self.end_ns - self.start_ns + frame_ns  # one pass, and the gap before the next
        self.finished = threading.Event()
        self.frames_emitted = 0
        self.late_ns_max = 0

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def recorded_frames(self) -> Iterator[Frame]:
        """One pass over the frames between ``--from`` and ``--to``, as recorded."""
        if self._reader is not None:
            for block in self._reader.blocks(self.start_ns, self.end_ns):
                yield from block.frames()
            return
        assert self._data is not None
        frames = self._data.frames
        times = frames.t_host_ns
        for k in range(len(frames)):
            if self.start_ns <= times[k] <= self.end_ns:
                yield frames.frame(k)

    def _wait_until(self, due_ns: int, stop: threading.Event) -> bool:
        """Wait for ``due_ns`` on the clock; True when ``stop`` was set."""
        wait_ns = due_ns - self.clock.now_ns()
        if wait_ns > 0 and self.clock.wait(wait_ns / 1e9, stop):
            return True
        return stop.is_set()

    def run(self, stop: threading.Event, emit: Callable[[Frame], None]) -> None:
        """Emit every frame at its due time until the end (or ``stop``; forever with ``loop``)."""
        origin = self.clock.now_ns()
        seq = 0
        try:
            while not stop.is_set():
                for frame in self.recorded_frames():
                    due = origin + round((frame.t_host_ns - self.start_ns) / self.speed)
                    if self._wait_until(due, stop):
                        return
                    now = self.clock.now_ns()
                    self.late_ns_max = max(self.late_ns_max, now - due)
                    frame.seq = seq
                    frame.t_host_ns = due
                    frame.t_last_byte_ns = now
                    emit(frame)
                    seq += 1
                    self.frames_emitted += 1
                if not self.loop:
                    return
                origin += round(self.pass_ns / self.speed)
        finally:
            self.finished.set()

"""The rig's history: a preallocated ring of the last N measured frames; no threads, no locks, one writer.

The pipeline pushes each frame right after assembly, before any stage changes it, so the ring
holds what the devices measured; stages read their history from it (the fill stage's deformation
fits, the angles stage's link lengths) instead of keeping copies of their own. ``history`` hands
out the ring's own arrays with the count written, for kernels that walk the ring in place (no
copy per frame); ``window`` copies out the newest frames in time order, for readers that want
plain arrays. The writer never blocks: when full, the oldest frame is overwritten and counted.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from capd.frame import BoolArray, FloatArray, Frame


@dataclass(frozen=True, slots=True)
class Window:
    """The newest ``len(seq)`` frames, oldest first, as arrays of shape (T, N, ...)."""

    seq: np.ndarray
    t_host_ns: np.ndarray
    positions: FloatArray
    rotations: FloatArray
    valid: BoolArray
    filled: BoolArray


class History(NamedTuple):
    """The ring's measured positions (H, N, 3) and validity (H, N) in place, in slot order (frame
    ``k`` in slot ``k % H``); how many frames count as written, and how many of the newest of
    them may be read (``kept``: the others are overwritten, or skipped)."""

    positions: FloatArray
    valid: BoolArray
    written: int
    kept: int


class Ring:
    """Fixed-capacity ring of frames for a rig of ``channel_count`` channels."""

    def __init__(self, capacity: int, channel_count: int) -> None:
        if capacity < 1:
            raise ValueError("ring capacity must be at least 1")
        self.capacity = capacity
        self.channel_count = channel_count
        self._seq = np.zeros(capacity, dtype=np.int64)
        self._t_host_ns = np.zeros(capacity, dtype=np.int64)
        self._positions = np.zeros((capacity, channel_count, 3))
        self._rotations = np.zeros((capacity, channel_count, 4))
        self._valid = np.zeros((capacity, channel_count), dtype=bool)
        self._filled = np.zeros((capacity, channel_count), dtype=bool)
        self._written = 0
        self.overwritten = 0

    def __len__(self) -> int:
        return min(self._written, self.capacity)

    @property
    def written(self) -> int:
        """Frames pushed since the ring was made."""
        return self._written

    def push(self, frame: Frame) -> None:
        """Store a copy of ``frame``'s arrays, overwriting the oldest when full; what counts as
        measured is what is valid and not filled."""
        slot = self._written % self.capacity
        if self._written >= self.capacity:
            self.overwritten += 1
        self._seq[slot] = frame.seq
        self._t_host_ns[slot] = frame.t_host_ns
        self._positions[slot] = frame.positions
        self._rotations[slot] = frame.rotations
        np.logical_and(frame.valid, ~frame.filled, out=self._valid[slot])
        self._filled[slot] = frame.filled
        self._written += 1

    def history(self, skip: int = 0) -> History:
        """The ring in place (no copy) without its newest ``skip`` frames: a frame being processed
        is pushed already, and a reader that wants only the frames before it skips one."""
        written = max(self._written - skip, 0)
        return History(self._positions, self._valid, written, min(written, self.capacity - skip))

    def window(self, length: int) -> Window:
        """The newest ``length`` frames (fewer if the ring holds fewer), oldest first, copied out."""
        count = min(length, len(self))
        end = self._written
        slots = np.arange(end - count, end) % self.capacity
        return Window(
            seq=self._seq[slots],
            t_host_ns=self._t_host_ns[slots],
            positions=self._positions[slots],
            rotations=self._rotations[slots],
            valid=self._valid[slots],
            filled=self._filled[slots],
        )

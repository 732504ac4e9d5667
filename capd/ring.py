"""A preallocated ring of the last N frames of one rig; no threads, no locks, one writer.

Readers take the latest frame or a window of the newest frames as numpy views copied out.
The writer never blocks: when full, the oldest frame is overwritten and counted.
"""

from __future__ import annotations

from dataclasses import dataclass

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

    def push(self, frame: Frame) -> None:
        """Store a copy of ``frame``'s arrays, overwriting the oldest when full."""
        slot = self._written % self.capacity
        if self._written >= self.capacity:
            self.overwritten += 1
        self._seq[slot] = frame.seq
        self._t_host_ns[slot] = frame.t_host_ns
        self._positions[slot] = frame.positions
        self._rotations[slot] = frame.rotations
        self._valid[slot] = frame.valid
        self._filled[slot] = frame.filled
        self._written += 1

    def window(self, length: int) -> Window:
        """The newest ``length`` frames (fewer if the ring holds fewer), oldest first."""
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

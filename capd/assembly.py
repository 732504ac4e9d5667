"""Rig assembly: readings from one or more devices into frames of the whole actor; no I/O.

The default assembler (``SensorAssembler``) handles 6-DOF/3-DOF samples: a frame is complete when
the rig's leader device has reported every one of its channels since the last frame (one FASTRAK
cycle across its stations); the other devices contribute their latest samples, marked invalid
once older than ``stale_s``. Other rig kinds (an optical rig reconstructing markers from camera
blobs) register their own assembler in ``ASSEMBLERS``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from capd.clock_filter import ClockFilter
from capd.frame import IDENTITY_QUATERNION, Frame, Reading, RigLayout, Sample
from capd.rig_context import RigContext
from capd.skeleton import Skeleton


class Assembler(Protocol):
    """Turns readings into frames; called from device reader threads under the pipeline's lock."""

    layout: RigLayout

    def add(self, device: str, readings: Sequence[Reading]) -> list[Frame]:
        """Take ``device``'s new readings; return the frames they complete, oldest first."""
        ...


@dataclass(frozen=True)
class AssemblerSpec:
    """A rig kind other than plain sensors: its options, the layout of the frames it makes (from
    its options, the rig's skeleton and name) and how to build its assembler, given the devices'
    names and channels and the rig's context (whose layout is the one ``layout`` gave)."""

    kind: str
    options: type[Any]
    layout: Callable[[Any, Skeleton | None, str], RigLayout]
    build: Callable[[Any, Sequence[tuple[str, list[int]]], RigContext], Assembler]


ASSEMBLERS: dict[str, str] = {"optical": "capd.optical.assembler"}


def assembler_spec(kind: str) -> AssemblerSpec | None:
    module = ASSEMBLERS.get(kind)
    if module is None:
        return None
    spec: AssemblerSpec = importlib.import_module(module).SPEC
    return spec


_NO_SAMPLE = Sample("", 0, 0, (0.0, 0.0, 0.0), None, valid=False)


class SensorAssembler:
    """Frames from samples; the leader device's cycle sets the rig's frame rate."""

    def __init__(self, layout: RigLayout, leader: str, stale_s: float = 0.1) -> None:
        self.layout = layout
        self.leader = leader
        self.stale_ns = round(stale_s * 1e9)
        # The newest sample of each channel; arrays are built once per frame, not per sample.
        self._latest: list[Sample | None] = [None] * len(layout)
        self._leader_indices = {i for i, channel in enumerate(layout.channels) if channel.device == leader}
        self._pending: set[int] = set(self._leader_indices)
        self._seq = 0
        self.unknown_channels = 0  # samples for channels the rig does not list
        self.clock = ClockFilter()  # frame times de-jittered from the leader's arrivals

    def _emit(self, last: Sample) -> Frame:
        now = last.t_host_ns
        oldest = now - self.stale_ns
        samples = [s if s is not None else _NO_SAMPLE for s in self._latest]
        frame = Frame(
            seq=self._seq,
            t_host_ns=self.clock(now),
            positions=np.array([s.position for s in samples], dtype=np.float64),
            rotations=np.array([s.orientation or IDENTITY_QUATERNION for s in samples], dtype=np.float64),
            valid=np.array([s.valid and s.t_host_ns >= oldest for s in samples], dtype=bool),
            filled=np.zeros(len(samples), dtype=bool),
            residual=np.array([s.residual for s in samples], dtype=np.float64),
            t_device_ns=last.t_device_ns,
            t_last_byte_ns=now,
        )
        self._seq += 1
        self._pending = set(self._leader_indices)
        return frame

    def add(self, device: str, readings: Sequence[Reading]) -> list[Frame]:
        frames: list[Frame] = []
        index_of = self.layout.index_by_source
        for reading in readings:
            if not isinstance(reading, Sample):
                continue
            index = index_of.get((reading.device, reading.channel))
            if index is None:
                self.unknown_channels += 1
                continue
            if index in self._leader_indices and index not in self._pending:
                # A leader channel reported twice before the cycle completed (a station dropped
                # out): close the cycle with what we have rather than stall the rig.
                frames.append(self._emit(reading))
            self._latest[index] = reading
            self._pending.discard(index)
            if not self._pending and device == self.leader:
                frames.append(self._emit(reading))
        return frames

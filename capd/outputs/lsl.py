"""The LSL output (kind ``lsl``): the rig as one Lab Streaming Layer ``MoCap`` stream; no network code
of its own (liblsl, through pylsl, serves the stream and answers resolution).

One float32 sample per frame, laid out and described as ``capd.drivers.lsl.protocol`` says (the
XDF MoCap conventions), timestamped with the frame's acquisition time (when its last bytes
arrived, ``t_host_ns``) on LSL's clock: ``pylsl.local_clock`` and capd's monotonic clock are the
same clock on Linux (CLOCK_MONOTONIC), and the offset between them is measured when the outlet
opens so that elsewhere they need not be. The stream's ``source_id`` is stable (host, rig and
stream name unless configured), so LabRecorder and other inlets pick a restarted capd back up.
With ``joints = true`` the angles stage's joints go out as a second stream, ``NAME-joints``,
created at the first frame that has them (the joint names come with it).

Options (an ``[[output]]`` table with ``kind = "lsl"``): ``name`` (default the rig's name),
``source_id``, ``rate_hz`` (the nominal rate announced: the rig's by default; 0: irregular), ``manufacturer``,
``model`` and ``compensated_lag_s`` (the ``acquisition`` meta-data; by default from the devices'
families), ``joints``. liblsl reads its own network settings from ``lsl_api.cfg`` (``LSLAPICFG``).
"""

from __future__ import annotations

import logging
import socket
import threading
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from capd.clock import Clock
from capd.drivers.lsl import protocol as lp
from capd.errors import OutputError, Problem
from capd.frame import Channel, ChannelKind, Frame, JointFrame, RigLayout
from capd.outputs import Output, OutputSpec
from capd.rig_context import RigContext

log = logging.getLogger("capd.lsl")

MANUFACTURERS = {
    "fastrak": "Polhemus",
    "liberty": "Polhemus",
    "patriot": "Polhemus",
    "isotrak": "Polhemus",
    "flock": "Ascension Technology",
    "trackir": "NaturalPoint",
    "wiimote": "Nintendo",
}
_CLOCK_PROBES = 16


@dataclass(frozen=True)
class LslOutputOptions:
    """The ``[[output]]`` keys of ``kind = "lsl"``."""

    name: str = ""
    source_id: str = ""
    rate_hz: float | None = None  # the nominal rate announced; None: the rig's; 0: irregular
    manufacturer: str = ""
    model: str = ""
    compensated_lag_s: float = 0.0
    joints: bool = False

    def check(self) -> list[Problem]:
        problems = []
        if self.rate_hz is not None and self.rate_hz < 0:
            problems.append(Problem("rate_hz", "must be 0 (irregular) or more"))
        if self.compensated_lag_s < 0:
            problems.append(Problem("compensated_lag_s", "must be 0 or more"))
        return problems


def _pylsl() -> Any:
    import pylsl  # noqa: PLC0415 - liblsl loads only when a rig streams LSL

    return pylsl


def lsl_minus_monotonic_s(clock: Clock) -> float:
    """LSL's clock less ``clock``'s monotonic time, in seconds, from the tightest of a few brackets."""
    local_clock = _pylsl().local_clock
    best: tuple[int, float] | None = None
    for _ in range(_CLOCK_PROBES):
        before = clock.now_ns()
        lsl = local_clock()
        after = clock.now_ns()
        if best is None or after - before < best[0]:
            best = (after - before, lsl - (before + after) / 2e9)
    assert best is not None
    return best[1]


def _mirror(element: ET.Element, target: Any) -> None:
    """Copy an ElementTree element's children into a pylsl XMLElement."""
    for child in element:
        if len(child):
            _mirror(child, target.append_child(child.tag))
        else:
            target.append_child_value(child.tag, child.text or "")


class LslOutlet:
    """One rig's frames as an LSL stream (and optionally its joints as a second one)."""

    kind = "lsl"

    def __init__(self, options: LslOutputOptions, layout: RigLayout, clock: Clock, rate_hz: float = 0.0) -> None:
        self.options = options
        self.layout = layout
        self.clock = clock
        self.rate_hz = rate_hz if options.rate_hz is None else options.rate_hz
        self.stream_name = options.name or layout.name
        self.name = f"lsl {self.stream_name}"
        self.source_id = options.source_id or f"capd:{socket.gethostname()}:{layout.name}:{self.stream_name}"
        self.packer = lp.RowPacker(layout)
        self._row = np.zeros(self.packer.width, dtype=np.float32)
        self._families: list[str] = []
        self._outlet: Any = None
        self._joints: Any = None
        self._joint_packer: lp.RowPacker | None = None
        self._joint_row = np.zeros(0, dtype=np.float32)
        self._joint_names: tuple[str, ...] = ()
        self._offset_s = 0.0
        self.pushed = 0
        self.joint_samples = 0
        self.errors = 0
        self.last_error: str | None = None

    def describe(self, devices: list[dict[str, Any]]) -> None:
        """The rig's devices (their families name the acquisition system)."""
        self._families = sorted({str(d.get("family", "")) for d in devices if d.get("family")})

    def acquisition(self) -> tuple[str, str]:
        """The acquisition system's manufacturer and model, as the meta-data names them."""
        manufacturer = (
            self.options.manufacturer or ", ".join(sorted({MANUFACTURERS.get(f, f) for f in self._families})) or "capd"
        )
        model = self.options.model or ", ".join(self._families) or "capd"
        return manufacturer, model

    def stream_info(self, name: str, source_id: str, layout: RigLayout) -> Any:
        """A pylsl StreamInfo of ``layout``'s channels with the MoCap meta-data."""
        pylsl = _pylsl()
        info = pylsl.StreamInfo(
            name, lp.STREAM_TYPE, len(lp.rig_channels(layout)), self.rate_hz, pylsl.cf_float32, source_id
        )
        manufacturer, model = self.acquisition()
        _mirror(lp.description(layout, manufacturer, model, self.options.compensated_lag_s), info.desc())
        return info

    def open(self) -> None:
        pylsl = _pylsl()
        self._offset_s = lsl_minus_monotonic_s(self.clock)
        try:
            self._outlet = pylsl.StreamOutlet(self.stream_info(self.stream_name, self.source_id, self.layout))
        except RuntimeError as error:
            raise OutputError(f"LSL stream {self.stream_name!r}: {error}") from None
        log.info("LSL stream %r (%s) open", self.stream_name, self.source_id)

    def lsl_time(self, t_host_ns: int) -> float:
        """A monotonic time in ns as a time on LSL's clock, in seconds."""
        return t_host_ns / 1e9 + self._offset_s

    def send(self, frame: Frame) -> None:
        outlet = self._outlet
        if outlet is None:
            return
        timestamp = self.lsl_time(frame.t_host_ns)
        try:
            outlet.push_chunk(self.packer.pack(frame, self._row)[None, :], timestamp)
            self.pushed += 1
            if frame.joints is not None and self.options.joints:
                self._send_joints(frame.joints, timestamp)
        except (RuntimeError, ValueError) as error:  # liblsl refused the sample
            self.errors += 1
            if str(error) != self.last_error:
                log.warning("%s: %s", self.name, error)
            self.last_error = str(error)

    def _send_joints(self, joints: JointFrame, timestamp: float) -> None:
        names = tuple(joints.names)
        if names != self._joint_names:
            layout = RigLayout(
                f"{self.layout.name}-joints", [Channel(n, ChannelKind.JOINT, "joints", i) for i, n in enumerate(names)]
            )
            self._joint_packer = lp.RowPacker(layout)
            self._joint_row = np.zeros(self._joint_packer.width, dtype=np.float32)
            self._joints = _pylsl().StreamOutlet(
                self.stream_info(f"{self.stream_name}-joints", f"{self.source_id}:joints", layout)
            )
            self._joint_names = names
        assert self._joint_packer is not None
        row = self._joint_packer.pack_arrays(
            joints.positions, joints.global_rotations, joints.valid, np.zeros(len(names), dtype=bool), self._joint_row
        )
        self._joints.push_chunk(row[None, :], timestamp)
        self.joint_samples += 1

    def lsl_stream(self) -> str:
        """The stream as discovery names it: ``name/source_id``."""
        return f"{self.stream_name}/{self.source_id}"

    def worker(self) -> Callable[[threading.Event], None] | None:
        return None

    def status(self) -> dict[str, Any]:
        outlet = self._outlet
        return {
            "name": self.name,
            "kind": self.kind,
            "stream": self.stream_name,
            "source_id": self.source_id,
            "samples": self.pushed,
            "joint_samples": self.joint_samples,
            "consumers": bool(outlet is not None and outlet.have_consumers()),
            "errors": self.errors,
            "last_error": self.last_error,
        }

    def close(self) -> None:
        # liblsl withdraws the stream when the outlet is destroyed.
        self._outlet = None
        self._joints = None


def build(options: LslOutputOptions, context: RigContext) -> Output:
    """The rig's stream, announced at the rig's rate unless ``rate_hz`` says otherwise."""
    return LslOutlet(options, context.layout, context.clock, context.rate_hz)


SPEC = OutputSpec(kind="lsl", options=LslOutputOptions, build=build)

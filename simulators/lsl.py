"""A simulated LSL motion-capture sender (``sim://lsl``): capd's own LSL output fed with the
simulated performer's motion, so the ``lsl`` driver reads a real LSL stream within one process.

Parameters: ``objects`` (how many sensors, 4), ``rate`` (Hz, 120), ``name`` (the stream's name and
``source_id``; a new one each time by default). The objects are called ``sim-1`` … ``sim-N``, as
the driver's ``objects`` option names them. The simulator starts no thread: ``serve`` pushes one
sample per period on the thread the pipeline gives it.
"""

from __future__ import annotations

import threading
import uuid
from collections.abc import Mapping

from capd.clock import Clock
from capd.drivers.lsl.link import LslLink
from capd.frame import Channel, ChannelKind, Frame, RigLayout
from capd.outputs.lsl import LslOutlet, LslOutputOptions
from capd.simulators import SimulatedDevice
from capd.simulators.motion import true_pose


def start(params: Mapping[str, str], clock: Clock) -> SimulatedDevice:
    count = int(params.get("objects", "4"))
    rate_hz = float(params.get("rate", "120"))
    if count < 1 or rate_hz <= 0:
        raise ValueError("objects must be at least 1 and rate more than 0")
    name = params.get("name") or f"capd-sim-{uuid.uuid4().hex[:10]}"
    layout = RigLayout("sim", [Channel(f"sim-{i}", ChannelKind.SENSOR, "sim", i) for i in range(1, count + 1)])
    options = LslOutputOptions(
        name=name, source_id=name, rate_hz=rate_hz, manufacturer="capd", model="simulated performer"
    )
    outlet = LslOutlet(options, layout, clock)
    outlet.open()
    period_ns = round(1e9 / rate_hz)

    def serve(stop: threading.Event) -> None:
        origin = next_ns = clock.now_ns()
        seq = 0
        while not stop.is_set():
            now = clock.now_ns()
            if now >= next_ns:
                frame = Frame.empty(count, seq, now)
                for i in range(count):
                    pose = true_pose(i + 1, (now - origin) / 1e9)
                    frame.positions[i] = pose.position
                    frame.rotations[i] = pose.orientation
                frame.valid[:] = True
                outlet.send(frame)
                seq += 1
                next_ns = max(next_ns + period_ns, now)
            clock.wait(max(0.0, (next_ns - clock.now_ns()) / 1e9), stop)

    return SimulatedDevice(link=LslLink(f"lsl://source_id={name}"), serve=serve, close=outlet.close)

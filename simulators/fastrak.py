"""A simulated FASTRAK: answers commands and emits records on the driver's own protocol module.

The model is pure (bytes in, bytes out, time passed in); ``start`` serves it on a
pseudo-terminal for ``sim://fastrak`` links and ``capd sim fastrak``. Like the unit it starts
polled, in ASCII, in inches with the default output list; it emits one record per 1/120 s in
continuous mode, round-robin over the active stations (so each of N stations gets 120/N Hz),
and a record is put on the line only when the baud rate has had time to carry it: a cycle the
line cannot carry is dropped, as the manual says. ``simultaneous`` mode (a load test, not a
FASTRAK) emits every station each cycle at ``rate_hz``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field

from capd import quat
from capd.clock import Clock
from capd.drivers.fastrak import protocol as ft
from capd.drivers.fastrak.driver import FAMILY
from capd.simulators import SimulatedDevice
from capd.simulators.motion import Pose, true_pose

UNITS_PER_METRE = {False: 1.0 / 0.0254, True: 100.0}  # keyed by "metric"
SYSTEM_RATE_HZ = 120.0


@dataclass
class FastrakModel:
    """The unit's state machine; the simulator's half of ``drivers.fastrak.protocol``."""

    stations: int = 4
    baud: int = FAMILY.serial_defaults.baud
    rate_hz: float = SYSTEM_RATE_HZ
    simultaneous: bool = False
    continuous: bool = False
    binary: bool = False
    metric: bool = False
    active: set[int] = field(default_factory=set)
    formats: dict[int, tuple[int, ...]] = field(default_factory=dict)  # output list per station
    records_sent: int = 0
    sent: deque[tuple[int, int]] = field(default_factory=lambda: deque(maxlen=100_000))  # (station, sampled at)
    cycles_dropped: int = 0
    _commands: ft.CommandDecoder = field(default_factory=ft.CommandDecoder)
    _out: deque[tuple[int, bytes]] = field(default_factory=deque)  # (release time, bytes)
    _line_free_ns: int = 0
    _next_cycle_ns: int | None = None
    _cycle_index: int = 0
    _origin_ns: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.stations <= ft.MAX_STATIONS:
            raise ValueError(f"a simulated FASTRAK has 1-{ft.MAX_STATIONS} stations")
        self.active = set(range(1, self.stations + 1))

    # ------------------------------------------------------------------ what the unit reports

    def pose_at(self, station: int, t_ns: int) -> Pose:
        """The true pose of ``station`` at monotonic time ``t_ns``, in capd's conventions."""
        return true_pose(station, (t_ns - self._origin_ns) / 1e9)

    def set_origin(self, t_ns: int) -> None:
        self._origin_ns = t_ns

    def record_for(self, station: int, t_ns: int) -> ft.PoseRecord:
        pose = self.pose_at(station, t_ns)
        scale = UNITS_PER_METRE[self.metric]
        x, y, z = pose.position
        wire = quat.flip_y_z(pose.orientation)  # Z up -> the unit's Z down (its own inverse)
        qx, qy, qz, qw = wire
        return ft.PoseRecord(
            station=station,
            position=(x * scale, -y * scale, -z * scale),
            euler=quat.to_zyx_degrees(wire),
            quaternion=(qw, qx, qy, qz),
            x_cosines=(1.0, 0.0, 0.0),
            y_cosines=(0.0, 1.0, 0.0),
            z_cosines=(0.0, 0.0, 1.0),
            stylus=False,
        )

    def format_for(self, station: int) -> ft.RecordFormat:
        return ft.RecordFormat(self.binary, self.formats.get(station, ft.DEFAULT_OUTPUT_LIST))

    def _status(self) -> ft.StatusRecord:
        flags = ft.FLAGS_ALWAYS_SET
        flags |= ft.FLAG_BINARY if self.binary else 0
        flags |= ft.FLAG_METRIC if self.metric else 0
        flags |= ft.FLAG_CONTINUOUS if self.continuous else 0
        sensor_map = sum(1 << (s - 1) for s in self.active if s <= 4)
        return ft.StatusRecord(1, flags, "   ", sensor_map)

    # ---------------------------------------------------------------------------- the line

    def _transmit(self, data: bytes, ready_ns: int, may_drop: bool = True) -> bool:
        """Queue ``data`` to finish at the line's pace; in continuous mode a solution that
        would wait more than a cycle for the line is dropped instead (False)."""
        start = max(ready_ns, self._line_free_ns)
        if may_drop and start - ready_ns > 1e9 / self.rate_hz:
            return False
        done = start + math.ceil(len(data) * 10 * 1e9 / self.baud)
        self._line_free_ns = done
        self._out.append((done, data))
        return True

    def _reply(self, record: ft.StatusRecord | ft.StationStateRecord | ft.OutputListRecord | ft.ErrorRecord,
               now_ns: int) -> None:
        self._transmit(ft.encode_reply(record), now_ns, may_drop=False)

    def _emit_pose(self, station: int, t_ns: int, may_drop: bool = True) -> None:
        fmt = self.format_for(station)
        if self._transmit(ft.encode_pose(self.record_for(station, t_ns), fmt), t_ns, may_drop):
            self.records_sent += 1
            self.sent.append((station, t_ns))
        else:
            self.cycles_dropped += 1

    # ------------------------------------------------------------------------- commands

    def receive(self, data: bytes, now_ns: int) -> None:
        """Act on bytes the host sent."""
        for command in self._commands.feed(data):
            self._act(command, now_ns)

    def _station_arg(self, command: ft.Command, index: int = 0) -> int | None:
        if len(command.args) <= index:
            return None
        text = command.args[index].strip()
        station = ft.STATION_CHARS.find(text) + 1 if len(text) == 1 else 0
        return station if 1 <= station <= self.stations else None

    def _act(self, command: ft.Command, now_ns: int) -> None:
        letter = command.letter
        if letter == "c":
            self.continuous = False
            self._next_cycle_ns = None
        elif letter == "C":
            self.continuous = True
            self._next_cycle_ns = now_ns
        elif letter in "fF":
            self.binary = letter == "f"
        elif letter in "uU":
            self.metric = letter == "u"
        elif letter == "P":
            for station in sorted(self.active):
                self._emit_pose(station, now_ns, may_drop=False)
        elif letter == "S":
            self._reply(self._status(), now_ns)
        elif letter in {ft.REINITIALIZE, "W"}:
            self._reset()
        elif letter == "l":
            self._station_state(command, now_ns)
        elif letter == "O":
            self._output_list(command, now_ns)
        elif letter in "HxvRbe\x0b\x13\x11":
            pass  # accepted; the simulated field has no hemisphere, filters or boresight to change
        else:
            self._reply(ft.ErrorRecord(letter + ",".join(command.args), -99), now_ns)

    def _reset(self) -> None:
        self.continuous = self.binary = self.metric = False
        self.formats.clear()
        self.active = set(range(1, self.stations + 1))
        self._next_cycle_ns = None

    def _station_state(self, command: ft.Command, now_ns: int) -> None:
        station = self._station_arg(command) or 1
        if len(command.args) >= 2:
            if command.args[1].strip() not in ("0", "1") or self._station_arg(command) is None:
                self._reply(ft.ErrorRecord("l" + ",".join(command.args), -3), now_ns)
                return
            (self.active.add if command.args[1].strip() == "1" else self.active.discard)(station)
            return
        order = [station, *[s for s in range(2, 5) if s != station]][:4]
        self._reply(ft.StationStateRecord(station, tuple(s in self.active for s in order)), now_ns)

    def _output_list(self, command: ft.Command, now_ns: int) -> None:
        station = self._station_arg(command)
        if station is None:
            self._reply(ft.ErrorRecord("O" + ",".join(command.args), -3), now_ns)
            return
        if len(command.args) == 1:
            items = self.formats.get(station, ft.DEFAULT_OUTPUT_LIST)
            self._reply(ft.OutputListRecord(station, items), now_ns)
            return
        try:
            items = ft.RecordFormat(False, tuple(int(a) for a in command.args[1:])).items
        except ValueError:
            self._reply(ft.ErrorRecord("O" + ",".join(command.args), -3), now_ns)
            return
        self.formats[station] = items

    # ---------------------------------------------------------------------------- faults

    @property
    def sensor_count(self) -> int:
        return self.stations

    def power_cycle(self, now_ns: int) -> None:
        """Lose power and boot again (``simulators.faults``): defaults, and the line's bytes lost."""
        self._reset()
        self._out.clear()

    def connect_sensor(self, sensor: int, connected: bool) -> None:
        """Plug a receiver in or out (``simulators.faults``): its station reports or falls silent."""
        (self.active.add if connected else self.active.discard)(sensor)

    # ---------------------------------------------------------------------------- output

    def poll(self, now_ns: int) -> bytes:
        """Everything the unit has finished putting on the line by ``now_ns``."""
        cycle_ns = 1e9 / self.rate_hz
        while self.continuous and self._next_cycle_ns is not None and self._next_cycle_ns <= now_ns:
            stations = sorted(self.active)
            if stations:
                if self.simultaneous:
                    for station in stations:
                        self._emit_pose(station, self._next_cycle_ns)
                else:
                    self._emit_pose(stations[self._cycle_index % len(stations)], self._next_cycle_ns)
            self._cycle_index += 1
            self._next_cycle_ns = round(self._next_cycle_ns + cycle_ns)
        out = bytearray()
        while self._out and self._out[0][0] <= now_ns:
            out += self._out.popleft()[1]
        return bytes(out)

    def next_event_ns(self) -> int | None:
        """When ``poll`` next has something to give, or None when idle."""
        times = [t for t in (self._next_cycle_ns if self.continuous else None,
                             self._out[0][0] if self._out else None) if t is not None]
        return min(times) if times else None


def model_from_params(params: Mapping[str, str]) -> FastrakModel:
    """A model from ``sim://fastrak?stations=4&baud=115200&rate=120&simultaneous=1`` parameters."""
    return FastrakModel(
        stations=int(params.get("stations", "4")),
        baud=int(params.get("baud", str(FAMILY.serial_defaults.baud))),
        rate_hz=float(params.get("rate", str(SYSTEM_RATE_HZ))),
        simultaneous=params.get("simultaneous", "0") in ("1", "true", "yes"),
    )


def start(params: Mapping[str, str], clock: Clock) -> SimulatedDevice:
    """Serve a simulated FASTRAK on a new pseudo-terminal (for ``sim://fastrak`` links)."""
    from capd.simulators.faults import with_faults  # noqa: PLC0415 - keeps the model importable alone
    from capd.simulators.pty import serve_on_pty  # noqa: PLC0415

    model = model_from_params(params)
    model.set_origin(clock.now_ns())
    served = with_faults(model, params.get("fault"), clock.now_ns())
    return serve_on_pty(served, clock, FAMILY.serial_defaults, params.get("link"))

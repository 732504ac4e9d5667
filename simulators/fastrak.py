"""A simulated FASTRAK: answers commands and emits records on the driver's own protocol module.

The model is pure (bytes in, bytes out, time passed in); ``start`` serves it on a
pseudo-terminal for ``sim://fastrak`` links and ``capd sim fastrak``. Like the unit it starts
polled, in ASCII, in inches with the default output list; it emits one record per 1/120 s in
continuous mode, round-robin over the active stations (so each of N stations gets 120/N Hz),
and a record is put on the line only when the baud rate has had time to carry it: a cycle the
line cannot carry is dropped, as the manual says. ``simultaneous`` mode (a load test, not a
FASTRAK) emits every station each cycle at ``rate_hz``. ``ThreeSpaceUnit`` holds what the
Isotrak II simulator shares with this one (the one-letter modes, status flags, station turns).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import ClassVar

from capd import quat
from capd.clock import Clock
from capd.drivers.fastrak import protocol as ft
from capd.simulators import SimulatedDevice
from capd.simulators.line import Cycles, LineUnit

UNITS_PER_METRE = {False: 1.0 / 0.0254, True: 100.0}  # keyed by "metric"
SYSTEM_RATE_HZ = 120.0


@dataclass(kw_only=True)
class ThreeSpaceUnit(LineUnit[ft.Command]):
    """What the FASTRAK-style units (the FASTRAK, the Isotrak II) share: ``ft`` commands, the
    output modes one letter switches (c/C continuous, f/F binary, u/U metric) and the status
    flags that report them, and stations that take turns cycle by cycle."""

    continuous: bool = False
    binary: bool = False
    metric: bool = False
    _cycles: Cycles = field(default_factory=Cycles)

    continuous_restarts_cycles: ClassVar[bool] = False  # C: a cycle at once (or keep the one due)

    def _switch_mode(self, letter: str, now_ns: int) -> bool:
        """Carry out a one-letter mode command; False when ``letter`` is none."""
        if letter == "c":
            self.continuous = False
            self._cycles.stop()
        elif letter == "C":
            self.continuous = True
            (self._cycles.restart if self.continuous_restarts_cycles else self._cycles.start)(now_ns)
        elif letter in "fF":
            self.binary = letter == "f"
        elif letter in "uU":
            self.metric = letter == "u"
        else:
            return False
        return True

    def _reset_modes(self) -> None:
        self.continuous = self.binary = self.metric = False
        self._cycles.stop()

    def _status_flags(self) -> int:
        flags = ft.FLAGS_ALWAYS_SET
        flags |= ft.FLAG_BINARY if self.binary else 0
        flags |= ft.FLAG_METRIC if self.metric else 0
        flags |= ft.FLAG_CONTINUOUS if self.continuous else 0
        return flags

    def _cycles_due(self, now_ns: int, cycle_ns: float, every_station: bool = False) -> Iterator[tuple[int, list[int]]]:
        """Each cycle due by ``now_ns`` while continuous: when it samples and the stations it
        reports, the connected ones in turn (or all of them, ``every_station``)."""
        if not self.continuous:
            return
        for sampled in self._cycles.due(now_ns, cycle_ns):
            stations = sorted(self.connected)
            if stations:
                yield sampled, stations if every_station else [stations[self._cycles.index % len(stations)]]

    def _cycle_due_ns(self) -> int | None:
        return self._cycles.next_ns if self.continuous else None


@dataclass
class FastrakModel(ThreeSpaceUnit):
    """The unit's state machine; the simulator's half of ``drivers.fastrak.protocol``.

    ``connected`` holds the stations on (``l`` switches them, as does a receiver plugged in or out)."""

    stations: int = 4
    baud: int = ft.SERIAL_DEFAULTS.baud
    rate_hz: float = SYSTEM_RATE_HZ
    simultaneous: bool = False
    formats: dict[int, tuple[int, ...]] = field(default_factory=dict)  # output list per station

    continuous_restarts_cycles = True

    def __post_init__(self) -> None:
        if not 1 <= self.stations <= ft.MAX_STATIONS:
            raise ValueError(f"a simulated FASTRAK has 1-{ft.MAX_STATIONS} stations")
        self._power_on(ft.CommandDecoder(), self.baud, self.stations)

    @property
    def sensor_count(self) -> int:
        return self.stations

    # ------------------------------------------------------------------ what the unit reports

    def record_for(self, station: int, t_ns: int) -> ft.PoseRecord:
        position, wire = self._device_pose(station, t_ns, UNITS_PER_METRE[self.metric])
        qx, qy, qz, qw = wire
        return ft.PoseRecord(
            station=station,
            position=position,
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
        sensor_map = sum(1 << (s - 1) for s in self.connected if s <= 4)
        return ft.StatusRecord(1, self._status_flags(), "   ", sensor_map)

    # ---------------------------------------------------------------------------- the line

    def _reply(
        self, record: ft.StatusRecord | ft.StationStateRecord | ft.OutputListRecord | ft.ErrorRecord, now_ns: int
    ) -> None:
        self._line.send(ft.encode_reply(record), now_ns)

    def _emit_pose(self, station: int, t_ns: int, may_drop: bool = True) -> None:
        """In continuous mode a solution that would wait more than a cycle for the line is dropped."""
        data = ft.encode_pose(self.record_for(station, t_ns), self.format_for(station))
        self._send_records(data, [station], t_ns, drop_late_ns=1e9 / self.rate_hz if may_drop else None)

    # ------------------------------------------------------------------------- commands

    def _station_arg(self, command: ft.Command, index: int = 0) -> int | None:
        if len(command.args) <= index:
            return None
        text = command.args[index].strip()
        station = ft.STATION_CHARS.find(text) + 1 if len(text) == 1 else 0
        return station if 1 <= station <= self.stations else None

    def _act(self, command: ft.Command, now_ns: int) -> None:
        letter = command.letter
        if self._switch_mode(letter, now_ns):
            return
        if letter == "P":
            for station in sorted(self.connected):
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
        self._reset_modes()
        self.formats.clear()
        self.connected = set(range(1, self.stations + 1))

    def _station_state(self, command: ft.Command, now_ns: int) -> None:
        station = self._station_arg(command) or 1
        if len(command.args) >= 2:
            if command.args[1].strip() not in ("0", "1") or self._station_arg(command) is None:
                self._reply(ft.ErrorRecord("l" + ",".join(command.args), -3), now_ns)
                return
            self.connect_sensor(station, command.args[1].strip() == "1")
            return
        order = [station, *[s for s in range(2, 5) if s != station]][:4]
        self._reply(ft.StationStateRecord(station, tuple(s in self.connected for s in order)), now_ns)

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

    def power_cycle(self, now_ns: int) -> None:
        """Lose power and boot again (``simulators.faults``): defaults, and the line's bytes lost."""
        self._reset()
        self._line.clear()

    # ---------------------------------------------------------------------------- output

    def poll(self, now_ns: int) -> bytes:
        """Everything the unit has finished putting on the line by ``now_ns``."""
        for sampled, stations in self._cycles_due(now_ns, 1e9 / self.rate_hz, every_station=self.simultaneous):
            for station in stations:
                self._emit_pose(station, sampled)
        return self._line.poll(now_ns)


def model_from_params(params: Mapping[str, str]) -> FastrakModel:
    """A model from ``sim://fastrak?stations=4&baud=115200&rate=120&simultaneous=1`` parameters."""
    return FastrakModel(
        stations=int(params.get("stations", "4")),
        baud=int(params.get("baud", str(ft.SERIAL_DEFAULTS.baud))),
        rate_hz=float(params.get("rate", str(SYSTEM_RATE_HZ))),
        simultaneous=params.get("simultaneous", "0") in ("1", "true", "yes"),
    )


def start(params: Mapping[str, str], clock: Clock) -> SimulatedDevice:
    """Serve a simulated FASTRAK on a new pseudo-terminal (for ``sim://fastrak`` links)."""
    from capd.simulators.pty import serve_started  # noqa: PLC0415 - keeps the model importable alone

    return serve_started(model_from_params(params), params, clock, ft.SERIAL_DEFAULTS)

"""A simulated Polhemus Isotrak II, on the driver's own protocol module; not the driver.

The model is pure (bytes in, bytes out, time passed in); ``start`` serves it on a pseudo-terminal
for ``sim://isotrak`` links and ``capd sim isotrak``. Like the unit it starts polled, in ASCII,
and says nothing until asked. The system cycles at ``rate_hz`` (60 Hz by default, the classic
figure; the reference leaves it unverified) and its receivers take turns, so each of two gets
30 Hz; a record the line cannot carry within a cycle is dropped. Binary records follow the one
list the Isotrak has for every station (``O2,11``: position and quaternion). ASCII records, which
capd's driver never asks for, use the FASTRAK's 7-character fields. Commands it does not know are
ignored, as the reference gives no error record for the Isotrak [inferred].
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from capd import quat
from capd.clock import Clock
from capd.drivers.fastrak import protocol as ft
from capd.drivers.isotrak import protocol as ip
from capd.simulators import SimulatedDevice
from capd.simulators.fastrak import ThreeSpaceUnit

SYSTEM_RATE_HZ = 60.0
INCHES_PER_METRE = 1.0 / 0.0254
BOOT_S = 1.0
DEFAULT_HEMISPHERE = (1.0, 0.0, 0.0)
_ASCII_LIST = ft.RecordFormat(False, ft.DEFAULT_OUTPUT_LIST)


@dataclass
class IsotrakModel(ThreeSpaceUnit):
    """The unit's state machine; the simulator's half of ``drivers.isotrak.protocol``."""

    stations: int = 2
    baud: int = ip.SERIAL_DEFAULTS.baud
    rate_hz: float = SYSTEM_RATE_HZ
    binary_list: bool = False  # whether ``O2,11`` was given
    hemispheres: dict[int, tuple[float, float, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 1 <= self.stations <= ip.MAX_STATIONS:
            raise ValueError(f"a simulated Isotrak II has 1-{ip.MAX_STATIONS} stations")
        self._power_on(ft.CommandDecoder(), self.baud, self.stations)

    @property
    def sensor_count(self) -> int:
        return self.stations

    def _pose_metres(self, station: int, t_ns: int) -> tuple[tuple[float, float, float], quat.Quaternion]:
        """Position (metres) and orientation in the unit's Z-down axes and chosen hemisphere."""
        return self._device_pose(station, t_ns, 1.0, self.hemispheres.get(station, DEFAULT_HEMISPHERE))

    def record_for(self, station: int, t_ns: int) -> ip.PoseRecord:
        position, (qx, qy, qz, qw) = self._pose_metres(station, t_ns)
        return ip.PoseRecord(
            station,
            ip.NO_STYLUS,
            (
                ip.counts_from_metres(position[0]),
                ip.counts_from_metres(position[1]),
                ip.counts_from_metres(position[2]),
            ),
            (ip.counts_from_unit(qw), ip.counts_from_unit(qx), ip.counts_from_unit(qy), ip.counts_from_unit(qz)),
        )

    def _record_bytes(self, station: int, t_ns: int) -> bytes:
        if self.binary and self.binary_list:
            return ip.encode_pose(self.record_for(station, t_ns))
        position, wire = self._pose_metres(station, t_ns)
        scale = 100.0 if self.metric else INCHES_PER_METRE
        record = ft.PoseRecord(
            station=station,
            position=(position[0] * scale, position[1] * scale, position[2] * scale),
            euler=quat.to_zyx_degrees(wire),
        )
        return ft.encode_pose(record, _ASCII_LIST)

    def _status(self) -> ip.StatusRecord:
        return ip.StatusRecord(1, self._status_flags(), "   ", "2.0")

    # ---------------------------------------------------------------------------- commands

    def _act(self, command: ft.Command, now_ns: int) -> None:
        letter = command.letter
        if self._switch_mode(letter, now_ns):
            return
        if letter == "P":
            for station in sorted(self.connected):
                self._send_records(self._record_bytes(station, now_ns), [station], now_ns)
        elif letter == "S":
            self._line.send(ip.encode_status(self._status()), now_ns)
        elif letter == "O":
            self.binary_list = tuple(a.strip() for a in command.args) == ip.BINARY_OUTPUT_LIST
        elif letter == "H":
            self._hemisphere(command)
        elif letter == ip.REINITIALIZE:
            self._reset()

    def _hemisphere(self, command: ft.Command) -> None:
        try:
            station = int(command.args[0])
            x, y, z = (float(a) for a in command.args[1:])
        except (ValueError, IndexError):
            return
        if 1 <= station <= ip.MAX_STATIONS:
            self.hemispheres[station] = (x, y, z)

    def _reset(self) -> None:
        self._reset_modes()
        self.binary_list = False
        self.hemispheres.clear()
        self._line.clear()

    # ------------------------------------------------------------------------------ faults

    def power_cycle(self, now_ns: int) -> None:
        """Lose power and boot again: defaults, and deaf for ``BOOT_S``."""
        self._reset()
        self._commands = ft.CommandDecoder()
        self._deaf_for(now_ns, BOOT_S)

    # ------------------------------------------------------------------------------ output

    def poll(self, now_ns: int) -> bytes:
        """Everything the unit has finished putting on the line by ``now_ns``."""
        cycle_ns = 1e9 / self.rate_hz
        for sampled, (station,) in self._cycles_due(now_ns, cycle_ns):
            self._send_records(self._record_bytes(station, sampled), [station], sampled, drop_late_ns=cycle_ns)
        return self._line.poll(now_ns)


def model_from_params(params: Mapping[str, str]) -> IsotrakModel:
    """A model from ``sim://isotrak?stations=2&baud=9600&rate=60`` parameters."""
    return IsotrakModel(
        stations=int(params.get("sensors", params.get("stations", "2"))),
        baud=int(params.get("baud", str(ip.SERIAL_DEFAULTS.baud))),
        rate_hz=float(params.get("rate", str(SYSTEM_RATE_HZ))),
    )


def start(params: Mapping[str, str], clock: Clock) -> SimulatedDevice:
    """Serve a simulated Isotrak II on a new pseudo-terminal (for ``sim://isotrak`` links)."""
    from capd.simulators.pty import serve_started  # noqa: PLC0415 - keeps the model importable alone

    return serve_started(model_from_params(params), params, clock, ip.SERIAL_DEFAULTS)

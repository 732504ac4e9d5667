"""A simulated Polhemus Liberty or Patriot, on the driver's own protocol module; not the driver.

The model is pure (bytes in, bytes out, time passed in); ``start`` serves it on a pseudo-terminal
(``sim://liberty``, ``sim://patriot``, ``capd sim liberty``) or, with ``usb=1``, behind the bulk
endpoints of a fake Polhemus USB device (vendor 0x0F44, the product ID it has after the
vendor's firmware download, which the fake reports as done). Like the unit it starts polled,
in ASCII, in inches, with the default output list, and says nothing until asked. Every sensor
is sampled each cycle (Liberty 240 Hz, Patriot 60 Hz); a cycle whose frames the line cannot
carry within the cycle is dropped whole, while the frame counter keeps counting, as on the unit.
Positions are reported in the hemisphere ``H`` names (a sensor behind it reads mirrored).
Commands it does not know, stations it does not have and output items it cannot send are
refused with an error frame (in ASCII mode, a line of text).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from capd import quat
from capd.clock import Clock
from capd.drivers.liberty import protocol as lp
from capd.simulators import SimulatedDevice
from capd.simulators.faults import started
from capd.simulators.line import LineUnit
from capd.simulators.motion import true_poses

if TYPE_CHECKING:
    from capd.simulators.pty import SerialModel

UNITS_PER_METRE = {False: 1.0 / 0.0254, True: 100.0}  # keyed by "metric"
RATE_HZ = {"liberty": 240.0, "patriot": 60.0}
MAX_SENSORS = {"liberty": 16, "patriot": 2}
TRACKER_TYPE = {"liberty": 1, "patriot": 2}  # [inferred] numbering of the WhoAmI type byte
BANNER = {
    "liberty": "Liberty 240/16 (capd simulator) firmware 3.0\r\n",
    "patriot": "Patriot (capd simulator) firmware 2.0\r\n",
}
READY = {"patriot": b"Patriot Ready!\r\n"}
USB_PRODUCT = {"liberty": 0xFF20, "patriot": 0xEF20}  # the HS models, firmware downloaded
USB_BAUD_EQUIVALENT = 12_000_000  # a full-speed USB pipe, never the bottleneck
BOOT_S = 1.0  # after a power cycle the unit ignores the host this long
DEFAULT_HEMISPHERE = (1.0, 0.0, 0.0)
CYCLES_AHEAD = 48  # continuous cycles encoded in one pass (0.2 s at 240 Hz): motion is a function of time
Cycle = tuple[bytes, list[int]]  # a cycle's frames joined, and where each station's ends


@dataclass
class LibertyModel(LineUnit[lp.Command]):
    """The unit's state machine; the simulator's half of ``drivers.liberty.protocol``."""

    family: str = "liberty"
    sensors: int = 4
    baud: int = lp.SERIAL_DEFAULTS.baud
    rate_hz: float = 0.0  # 0: the family's own rate
    continuous: bool = False
    binary: bool = False
    metric: bool = False
    lists: dict[int, tuple[int, ...]] = field(default_factory=dict)
    hemispheres: dict[int, tuple[float, float, float]] = field(default_factory=dict)
    _timestamp_origin_ns: int = 0
    _next_cycle: int | None = None  # the index of the next cycle to send while continuous
    _ahead: tuple[tuple[object, ...], int, list[Cycle]] | None = None  # (set-up, first cycle, cycles)

    def __post_init__(self) -> None:
        if self.family not in RATE_HZ:
            raise ValueError(f"no simulated Polhemus {self.family!r} (liberty or patriot)")
        if not 1 <= self.sensors <= MAX_SENSORS[self.family]:
            raise ValueError(f"a simulated {self.family} has 1-{MAX_SENSORS[self.family]} sensors")
        self.rate_hz = self.rate_hz or RATE_HZ[self.family]
        self._power_on(lp.CommandDecoder(), self.baud, self.sensors)

    @property
    def sensor_count(self) -> int:
        return self.sensors

    @property
    def preamble(self) -> bytes:
        return lp.PREAMBLES[self.family]

    @property
    def cycle_ns(self) -> float:
        return 1e9 / self.rate_hz

    # ------------------------------------------------------------------ what the unit reports

    def set_origin(self, t_ns: int) -> None:
        super().set_origin(t_ns)
        self._timestamp_origin_ns = t_ns

    def cycle_start_ns(self, cycle: int) -> int:
        """When the unit sampled cycle ``cycle`` (its frame count) on its own grid."""
        return self._origin_ns + round(cycle * self.cycle_ns)

    def frame_count_at(self, t_ns: int) -> int:
        """The cycle sampled last at ``t_ns``."""
        return max(0, math.floor((t_ns - self._origin_ns + 0.5) / self.cycle_ns))

    def record_for(self, station: int, t_ns: int, command: int) -> lp.PnoRecord:
        hemisphere = self.hemispheres.get(station, DEFAULT_HEMISPHERE)
        position, wire = self._device_pose(station, t_ns, UNITS_PER_METRE[self.metric], hemisphere)
        qx, qy, qz, qw = wire
        return lp.PnoRecord(
            station=station,
            preamble=self.preamble,
            command=command,
            position=position,
            euler=quat.to_zyx_degrees(wire),
            matrix=quat.to_matrix(wire),
            quaternion=(qw, qx, qy, qz),
            timestamp_ms=((t_ns - self._timestamp_origin_ns) // 1_000_000) & 0xFFFFFFFF,
            frame_count=self.frame_count_at(t_ns) & 0xFFFFFFFF,
            stylus=0,
            distortion=0,
            sync=0,
        )

    def _cycles(self, stations: list[int], sampled_ns: list[int], command: int) -> list[Cycle]:
        """The frames of ``stations`` in cycles sampled at ``sampled_ns``, each cycle's joined and
        where each station's frame ends in it: ``record_for`` and ``lp.encode_pno`` for every
        station and cycle, in one array pass (motion, axes, encoding)."""
        if not stations:
            return [(b"", [])] * len(sampled_ns)
        t_ns = np.array(sampled_ns, dtype=np.int64)
        positions, orientations = true_poses(stations, (t_ns - self._origin_ns) / 1e9)
        units = UNITS_PER_METRE[self.metric]
        positions = positions * np.array([units, -units, -units])  # the unit's axes: X forward, Z down
        toward = np.array([self.hemispheres.get(s, DEFAULT_HEMISPHERE) for s in stations])
        behind = (positions * toward).sum(axis=-1, keepdims=True) < 0  # in_hemisphere's test
        positions = np.where(behind, -positions, positions)
        wire = orientations * np.array([1.0, -1.0, -1.0, 1.0])  # quat.flip_y_z
        if not self.binary:
            euler = quat.zyx_degrees(wire)
            return [self._ascii_cycle(stations, positions[k], euler[k]) for k in range(len(sampled_ns))]
        lists = [self.lists.get(s, lp.DEFAULT_OUTPUT_LIST) for s in stations]
        each: dict[str, Callable[[], npt.NDArray[Any]]] = {  # per station and cycle: (cycles, stations, ...)
            "position": lambda: positions,
            "quaternion": lambda: wire[..., [3, 0, 1, 2]],
            "euler": lambda: quat.zyx_degrees(wire),
            "matrix": lambda: quat.matrices(wire),
        }
        frame_counts = [self.frame_count_at(t) & 0xFFFFFFFF for t in sampled_ns]
        per_cycle = {  # per cycle: (cycles, 1), the same for every station
            "timestamp_ms": ((t_ns - self._timestamp_origin_ns) // 1_000_000 & 0xFFFFFFFF)[:, None],
            "frame_count": np.array(frame_counts, dtype=np.int64)[:, None],
            "stylus": np.zeros((1, 1)),
            "distortion": np.zeros((1, 1)),
            "sync": np.zeros((1, 1)),
        }
        station_numbers = np.array(stations)
        ends = list(itertools.accumulate(map(_frame_size, lists)))
        cycles = np.empty((len(sampled_ns), ends[-1]), dtype=np.uint8)
        for items in dict.fromkeys(lists):  # each output list in use, its stations in one pass
            columns = [k for k, listed in enumerate(lists) if listed == items]
            values = {n: each[n]()[:, columns] if n in each else per_cycle[n] for n in lp.listed_fields(items)}
            shape = (len(sampled_ns), len(columns))
            frames = lp.encode_pno_frames(
                self.preamble, np.broadcast_to(station_numbers[columns], shape), command, values, items
            )
            if len(columns) == len(stations):  # one list for all: the frames are the cycles
                cycles = frames.reshape(len(sampled_ns), -1)
                break
            for frame, column in enumerate(columns):
                cycles[:, ends[column] - frames.shape[-1] : ends[column]] = frames[:, frame]
        return [(row.tobytes(), ends) for row in cycles]

    @staticmethod
    def _ascii_cycle(stations: list[int], positions: npt.NDArray[np.float64], euler: npt.NDArray[np.float64]) -> Cycle:
        lines = [
            (f"{station:2d}" + "".join(f"{v:9.3f}" for v in (*p, *e))).encode("ascii") + lp.CRLF
            for station, p, e in zip(stations, positions.tolist(), euler.tolist(), strict=True)
        ]
        return b"".join(lines), list(itertools.accumulate(map(len, lines)))

    def _streamed(self, cycle: int) -> tuple[list[int], bytes]:
        """The stations and frames of continuous cycle ``cycle``, from the batch encoded ahead
        (``CYCLES_AHEAD`` cycles in one pass), encoded again when the set-up changed."""
        stations = self._stations()
        setup = (
            tuple(stations), self.binary, self.metric, tuple(sorted(self.lists.items())),
            tuple(sorted(self.hemispheres.items())), self._origin_ns, self._timestamp_origin_ns, self.rate_hz,
        )  # fmt: skip
        ahead = self._ahead
        if ahead is None or ahead[0] != setup or not ahead[1] <= cycle < ahead[1] + len(ahead[2]):
            sampled = [self.cycle_start_ns(c) for c in range(cycle, cycle + CYCLES_AHEAD)]
            ahead = self._ahead = (setup, cycle, self._cycles(stations, sampled, lp.CMD_CONTINUOUS))
        return stations, ahead[2][cycle - ahead[1]][0]

    def _stations(self) -> list[int]:
        return sorted(self.connected)

    # ---------------------------------------------------------------------------- replies

    def _say(self, record: lp.Record, text: str, now_ns: int) -> None:
        data = lp.encode_record(record) if self.binary else text.encode("ascii", "replace") + lp.CRLF
        self._line.send(data, now_ns)

    def _refuse(self, command: lp.Command, code: int, why: str, now_ns: int) -> None:
        letter = ord(command.letter[0]) if command.letter else 0
        self._say(
            lp.ReplyRecord(0, letter, code, why.encode("ascii", "replace"), self.preamble), f"Error: {why}", now_ns
        )

    # --------------------------------------------------------------------------- commands

    def _station_arg(self, text: str) -> list[int] | None:
        """The stations ``text`` names (``*``: all), or None if it names none the unit has."""
        if text.strip() == "*":
            return list(range(1, MAX_SENSORS[self.family] + 1))
        try:
            station = int(text)
        except ValueError:
            return None
        return [station] if 1 <= station <= MAX_SENSORS[self.family] else None

    def _act(self, command: lp.Command, now_ns: int) -> None:
        letter, args = command.letter, command.args
        if letter == "C":
            self.continuous = True
            cycle = self.frame_count_at(now_ns)
            cycle += 1 if self.cycle_start_ns(cycle) < now_ns else 0
            self._next_cycle = max(cycle, self._next_cycle or 0)
        elif letter == "P":
            if self.continuous:
                self.continuous = False
                self._next_cycle = None
            else:
                self._single(now_ns)
        elif letter in ("F", "U"):
            if args not in (("0",), ("1",)):
                self._refuse(command, lp.ERROR_INVALID_PARAMETER, f"{letter} takes 0 or 1", now_ns)
            elif letter == "F":
                self.binary = args == ("1",)
            else:
                self.metric = args == ("1",)
        elif letter == "O":
            self._output_list(command, now_ns)
        elif letter == "H":
            self._hemisphere(command, now_ns)
        elif letter == lp.STATION_MAP:
            active = sum(1 << (s - 1) for s in self._stations())
            self._say(lp.StationMapRecord(active, active, self.preamble), f"{active:04X} {active:04X}", now_ns)
        elif letter == lp.WHOAMI:
            family = self.family
            identity = lp.IdentityRecord(MAX_SENSORS[family], TRACKER_TYPE[family], BANNER[family], self.preamble)
            self._say(identity, BANNER[family].strip(), now_ns)
        elif letter == lp.REINITIALIZE:
            self._reset(now_ns)
        elif letter == "Q":
            self._timestamp_origin_ns = now_ns
        elif letter in ("X", "Y", "B", "@B"):
            pass  # accepted; the simulated field has no filters or boresight to change
        else:
            self._refuse(command, lp.ERROR_INVALID_COMMAND, f"unknown command {letter!r}", now_ns)

    def _stations_named(self, command: lp.Command, now_ns: int) -> list[int] | None:
        """The stations ``command``'s first argument names, or None (refused) when it names none."""
        stations = self._station_arg(command.args[0]) if command.args else None
        if stations is None:
            self._refuse(command, lp.ERROR_INVALID_STATION, "no such station", now_ns)
        return stations

    def _output_list(self, command: lp.Command, now_ns: int) -> None:
        stations = self._stations_named(command, now_ns)
        if stations is None:
            return
        try:
            items = tuple(int(a) for a in command.args[1:])
            lp.check_output_list(items)
        except ValueError:
            self._refuse(command, lp.ERROR_INVALID_PARAMETER, "bad output list", now_ns)
            return
        for station in stations:
            self.lists[station] = items or lp.DEFAULT_OUTPUT_LIST

    def _hemisphere(self, command: lp.Command, now_ns: int) -> None:
        stations = self._stations_named(command, now_ns)
        if stations is None:
            return
        try:
            x, y, z = (float(a) for a in command.args[1:])
        except ValueError:
            self._refuse(command, lp.ERROR_INVALID_PARAMETER, "hemisphere takes x,y,z", now_ns)
            return
        for station in stations:
            self.hemispheres[station] = (x, y, z)

    def _single(self, now_ns: int) -> None:
        sampled = self.cycle_start_ns(self.frame_count_at(now_ns))
        stations = self._stations()
        ((frames, ends),) = self._cycles(stations, [sampled], lp.CMD_SINGLE)
        for station, start, end in zip(stations, [0, *ends], ends, strict=False):
            self._send_records(frames[start:end], [station], sampled, ready_ns=now_ns)

    def _reset(self, now_ns: int) -> None:
        self.continuous = self.binary = self.metric = False
        self.lists.clear()
        self.hemispheres.clear()
        self._next_cycle = None
        self._line.clear()
        self._timestamp_origin_ns = now_ns

    # ----------------------------------------------------------------------------- faults

    def power_cycle(self, now_ns: int) -> None:
        """Lose power and boot again: defaults, deaf for ``BOOT_S``, then (Patriot) a banner."""
        self._reset(now_ns)
        self._commands = lp.CommandDecoder()
        self._deaf_for(now_ns, BOOT_S)
        ready = READY.get(self.family)
        if ready:
            self._line.send(ready, self._deaf_until_ns)

    # ----------------------------------------------------------------------------- output

    def poll(self, now_ns: int) -> bytes:
        """Everything the unit has finished putting on the line by ``now_ns``."""
        cycle_ns = self.cycle_ns
        while self.continuous and self._next_cycle is not None and self.cycle_start_ns(self._next_cycle) <= now_ns:
            sampled = self.cycle_start_ns(self._next_cycle)
            stations, frames = self._streamed(self._next_cycle)
            if frames:
                self._send_records(frames, stations, sampled, drop_late_ns=cycle_ns)
            self._next_cycle += 1
        return self._line.poll(now_ns)

    def _cycle_due_ns(self) -> int | None:
        return None if self._next_cycle is None else self.cycle_start_ns(self._next_cycle)


def _frame_size(items: tuple[int, ...]) -> int:
    return lp.HEADER_LENGTH + sum(map(lp.item_size, items))


def family_model(family: str, params: Mapping[str, str]) -> LibertyModel:
    """A ``family`` (liberty or patriot) model from ``sim://liberty?sensors=4&baud=115200&rate=240`` parameters."""
    defaults = lp.SERIAL_DEFAULTS
    usb = params.get("usb", "0") in ("1", "true", "yes")
    return LibertyModel(
        family=family,
        sensors=int(params.get("sensors", params.get("stations", "2" if family == "patriot" else "4"))),
        baud=USB_BAUD_EQUIVALENT if usb else int(params.get("baud", str(defaults.baud))),
        rate_hz=float(params.get("rate", "0")),
    )


def model_from_params(params: Mapping[str, str]) -> LibertyModel:
    return family_model("liberty", params)


def start_family(family: str, params: Mapping[str, str], clock: Clock) -> SimulatedDevice:
    """Serve a simulated ``family`` unit on a pty, or on a fake USB backend with ``usb=1``."""
    served = started(family_model(family, params), params, clock)
    defaults = lp.SERIAL_DEFAULTS
    if params.get("usb", "0") in ("1", "true", "yes"):
        return _serve_on_usb(family, served, clock)
    from capd.simulators.pty import serve_on_pty  # noqa: PLC0415 - keeps the model importable alone

    return serve_on_pty(served, clock, defaults, params.get("link"))


def _serve_on_usb(family: str, served: SerialModel, clock: Clock) -> SimulatedDevice:
    from capd.drivers.links.usb import UsbBulkLink  # noqa: PLC0415 - pyusb only when asked for
    from capd.simulators.fakeusb import FakeUsbBackend, SerialModelUsbDevice  # noqa: PLC0415

    device = SerialModelUsbDevice(
        served,
        clock,
        ep_in=lp.USB_EP_IN,
        ep_out=lp.USB_EP_OUT,
        vendor=lp.USB_VENDOR,
        product=USB_PRODUCT[family],
        serial=f"SIM{family[0].upper()}0001",
        manufacturer="Polhemus (capd simulator)",
        product_name=lp.USB_PRODUCTS[USB_PRODUCT[family]],
    )
    backend = FakeUsbBackend([device])
    link = UsbBulkLink(lp.USB_VENDOR, USB_PRODUCT[family], ep_in=lp.USB_EP_IN, ep_out=lp.USB_EP_OUT, backend=backend)
    return SimulatedDevice(link=link, serve=device.serve, close=device.unplug)  # in memory: no path


def start(params: Mapping[str, str], clock: Clock) -> SimulatedDevice:
    """Serve a simulated Liberty (``sim://liberty``, ``capd sim liberty``); ``simulators.patriot``
    serves the Patriot."""
    return start_family("liberty", params, clock)

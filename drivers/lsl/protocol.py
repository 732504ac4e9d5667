"""LSL motion-capture streams as capd writes and reads them; pure: no pylsl, no sockets, no clock.

One sample of a rig is one row of float32 channels, laid out and described by the XDF MoCap
meta-data conventions: per capd channel ``PositionX/Y/Z`` (metres), then for 6-DOF channels
``OrientationA`` (the quaternion's scalar) and ``OrientationB/C/D`` (its x, y, z), then two
``Confidence`` channels, ``valid`` and ``filled`` (0 or 1). Each LSL channel names the capd
channel it belongs to as its ``marker`` (3-DOF markers) or ``object`` (6-DOF sensors, joints).
``setup/markers`` lists the capd channels with their kind, and ``acquisition`` says what made them.
The same description is the ``<desc>`` of an LSL stream and of an XDF stream header.

``parse_info`` reads such a description back, from capd or from any LSL MoCap app: channels are
grouped by marker/object (or by label prefix when a stream names neither), positions scaled to
metres from their unit, and a channel is valid where its confidence says so and its values are
finite. Missing values are sent as NaN.

The link hands the driver packets (``encode_description`` once per connection, then
``encode_samples``), so a take's raw bytes of an LSL device replay through the same driver.
"""

from __future__ import annotations

import math
import struct
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from capd.errors import ProtocolError
from capd.frame import BoolArray, ChannelKind, FloatArray, Frame, RigLayout

Float32Array = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.int64]

STREAM_TYPE = "MoCap"
POSITION_TYPES = ("PositionX", "PositionY", "PositionZ")
ORIENTATION_TYPES = ("OrientationA", "OrientationB", "OrientationC", "OrientationD")  # A is the scalar
CONFIDENCE = "Confidence"
VALID_SUFFIX = "valid"
FILLED_SUFFIX = "filled"
METRES_PER_UNIT = {
    "m": 1.0,
    "meter": 1.0,
    "meters": 1.0,
    "metre": 1.0,
    "metres": 1.0,
    "cm": 0.01,
    "centimeters": 0.01,
    "mm": 0.001,
    "millimeters": 0.001,
    "in": 0.0254,
    "inches": 0.0254,
}


@dataclass(frozen=True)
class ChannelInfo:
    """One LSL channel: its label, the capd channel it belongs to, its XDF type and unit."""

    label: str
    owner: str
    owner_tag: str  # "marker" or "object"
    type: str
    unit: str


def rig_channels(layout: RigLayout) -> list[ChannelInfo]:
    """The LSL channels of a rig, in the order ``RowPacker`` fills them."""
    channels: list[ChannelInfo] = []
    for channel in layout.channels:
        tag = "marker" if channel.kind is ChannelKind.MARKER else "object"
        name = channel.name
        channels += [ChannelInfo(f"{name}_{t[-1]}", name, tag, t, "meters") for t in POSITION_TYPES]
        if channel.kind is not ChannelKind.MARKER:
            channels += [ChannelInfo(f"{name}_q{t[-1]}", name, tag, t, "normalized") for t in ORIENTATION_TYPES]
        channels += [
            ChannelInfo(f"{name}_{flag}", name, tag, CONFIDENCE, "normalized") for flag in (VALID_SUFFIX, FILLED_SUFFIX)
        ]
    return channels


class RowPacker:
    """Frames into float32 rows of ``rig_channels``' layout: one gather from the frame's arrays."""

    def __init__(self, layout: RigLayout) -> None:
        count = len(layout)
        # A row gathers from [positions (3N), rotations (4N), valid (N), filled (N)], flattened.
        rotations, valid, filled = 3 * count, 7 * count, 8 * count
        gather: list[int] = []
        owner: list[int] = []
        is_value: list[bool] = []
        for i, channel in enumerate(layout.channels):
            columns = [3 * i, 3 * i + 1, 3 * i + 2]
            if channel.kind is not ChannelKind.MARKER:
                columns += [rotations + 4 * i + k for k in (3, 0, 1, 2)]  # x y z w -> A(w) B C D
            gather += [*columns, valid + i, filled + i]
            owner += [i] * (len(columns) + 2)
            is_value += [True] * len(columns) + [False, False]
        self.width = len(gather)
        self._gather = np.array(gather, dtype=np.int64)
        self._owner = np.array(owner, dtype=np.int64)
        self._is_value = np.array(is_value, dtype=bool)

    def pack(self, frame: Frame, out: Float32Array) -> Float32Array:
        """Write ``frame`` into ``out`` (``width`` floats); invalid channels' values are NaN."""
        return self.pack_arrays(frame.positions, frame.rotations, frame.valid, frame.filled, out)

    def pack_arrays(
        self, positions: FloatArray, rotations: FloatArray, valid: BoolArray, filled: BoolArray, out: Float32Array
    ) -> Float32Array:
        """``pack`` from the arrays of a frame (or of its joints)."""
        source = np.concatenate((positions.ravel(), rotations.ravel(), valid, filled))
        out[:] = source[self._gather]
        if not valid.all():
            out[self._is_value & ~valid[self._owner]] = np.nan
        return out


def description(layout: RigLayout, manufacturer: str, model: str, compensated_lag_s: float) -> ET.Element:
    """The ``<desc>`` of a rig's stream: channels, acquisition, setup."""
    desc = ET.Element("desc")
    channels = ET.SubElement(desc, "channels")
    for info in rig_channels(layout):
        element = ET.SubElement(channels, "channel")
        for key, value in (
            ("label", info.label),
            (info.owner_tag, info.owner),
            ("type", info.type),
            ("unit", info.unit),
        ):
            ET.SubElement(element, key).text = value
    acquisition = ET.SubElement(desc, "acquisition")
    ET.SubElement(acquisition, "manufacturer").text = manufacturer
    ET.SubElement(acquisition, "model").text = model
    ET.SubElement(acquisition, "compensated_lag").text = f"{compensated_lag_s:.6f}"
    setup = ET.SubElement(desc, "setup")
    ET.SubElement(setup, "name").text = layout.name
    markers = ET.SubElement(setup, "markers")
    for channel in layout.channels:
        marker = ET.SubElement(markers, "marker")
        ET.SubElement(marker, "label").text = channel.name
        ET.SubElement(marker, "kind").text = channel.kind.value
        ET.SubElement(marker, "device").text = channel.device
        ET.SubElement(marker, "device_channel").text = str(channel.device_channel)
    return desc


@dataclass(frozen=True)
class MocapObject:
    """One capd channel found in a stream: which columns hold what."""

    name: str
    kind: ChannelKind
    position: tuple[int, int, int]
    orientation: tuple[int, int, int, int] | None  # columns of A (scalar), B, C, D
    valid: int | None
    filled: int | None
    metres_per_unit: float
    device: str = ""
    device_channel: int = 0


@dataclass(frozen=True)
class MocapStream:
    """An LSL stream's header as capd reads it."""

    name: str
    type: str
    source_id: str
    hostname: str
    channel_count: int
    nominal_srate: float
    channel_format: str
    objects: list[MocapObject]
    unknown_units: list[str]


def _text(element: ET.Element | None, key: str) -> str:
    found = None if element is None else element.find(key)
    return (found.text or "").strip() if found is not None and found.text else ""


def _group(label: str, owner: str) -> str:
    if owner:
        return owner
    for separator in ("_", ".", ":"):
        if separator in label:
            return label.rsplit(separator, 1)[0]
    return label


def parse_info(xml: str | bytes) -> MocapStream:
    """An LSL stream info (``<info>`` with its ``<desc>``), from capd or another app."""
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as error:
        raise ProtocolError(f"stream header is not XML: {error}") from None
    if root.tag != "info":
        raise ProtocolError(f"stream header starts with <{root.tag}>, not <info>")
    try:
        count = int(_text(root, "channel_count") or "0")
        rate = float(_text(root, "nominal_srate") or "0")
    except ValueError as error:
        raise ProtocolError(f"stream header: {error}") from None
    desc = root.find("desc")
    elements = [] if desc is None else desc.findall("channels/channel")
    kinds: dict[str, tuple[ChannelKind, str, int]] = {}
    for marker in [] if desc is None else desc.findall("setup/markers/marker"):
        try:
            kinds[_text(marker, "label")] = (
                ChannelKind(_text(marker, "kind") or "sensor"),
                _text(marker, "device"),
                int(_text(marker, "device_channel") or "0"),
            )
        except ValueError:
            continue
    groups: dict[str, dict[str, int]] = {}
    units: dict[str, str] = {}
    for column, element in enumerate(elements[:count]):
        label = _text(element, "label")
        owner = _group(label, _text(element, "marker") or _text(element, "object"))
        kind = _text(element, "type")
        if kind == CONFIDENCE:
            kind = FILLED_SUFFIX if label.lower().endswith(FILLED_SUFFIX) else VALID_SUFFIX
        groups.setdefault(owner, {}).setdefault(kind, column)
        if kind in POSITION_TYPES:
            units.setdefault(owner, _text(element, "unit").lower() or "meters")
    objects = []
    unknown_units = []
    for owner, columns in groups.items():
        if not all(t in columns for t in POSITION_TYPES):
            continue
        unit = units.get(owner, "meters")
        if unit not in METRES_PER_UNIT:
            unknown_units.append(f"{owner}: {unit}")
        orientation: tuple[int, int, int, int] | None = None
        if all(t in columns for t in ORIENTATION_TYPES):
            a, b, c, d = (columns[t] for t in ORIENTATION_TYPES)
            orientation = (a, b, c, d)
        default_kind = ChannelKind.MARKER if orientation is None else ChannelKind.SENSOR
        channel_kind, device, device_channel = kinds.get(owner, (default_kind, "", 0))
        objects.append(
            MocapObject(
                owner,
                channel_kind,
                (columns["PositionX"], columns["PositionY"], columns["PositionZ"]),
                orientation,
                columns.get(VALID_SUFFIX),
                columns.get(FILLED_SUFFIX),
                METRES_PER_UNIT.get(unit, 1.0),
                device,
                device_channel,
            )
        )
    return MocapStream(
        name=_text(root, "name"),
        type=_text(root, "type"),
        source_id=_text(root, "source_id"),
        hostname=_text(root, "hostname"),
        channel_count=count,
        nominal_srate=rate,
        channel_format=_text(root, "channel_format"),
        objects=objects,
        unknown_units=unknown_units,
    )


@dataclass(frozen=True)
class Pose:
    """One object's values in one row, in capd's conventions."""

    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float] | None
    valid: bool
    filled: bool


def read_pose(obj: MocapObject, row: Sequence[float]) -> Pose:
    """What ``row`` (one sample's floats) says about ``obj``."""
    scale = obj.metres_per_unit
    x, y, z = (float(row[c]) * scale for c in obj.position)
    orientation = None
    values = [x, y, z]
    if obj.orientation is not None:
        a, b, c, d = (float(row[i]) for i in obj.orientation)
        orientation = (b, c, d, a)
        values += orientation
    valid = all(math.isfinite(v) for v in values)
    if obj.valid is not None:
        valid = valid and float(row[obj.valid]) > 0.5
    filled = obj.filled is not None and float(row[obj.filled]) > 0.5
    return Pose((x, y, z), orientation, valid, filled)


# --------------------------------------------------------------------- packets from the link

MAGIC = b"LSL"
DESCRIPTION = b"D"
SAMPLES = b"S"
_HEAD = struct.Struct("<3scI")  # magic, kind, payload length
_COUNT = struct.Struct("<HH")  # channels, samples
MAX_PAYLOAD = 1 << 24


@dataclass(frozen=True)
class DescriptionRecord:
    xml: str


@dataclass(frozen=True)
class SampleRecord:
    """One sample: how long before the packet was read it was acquired (ns), and its floats."""

    age_ns: int
    values: tuple[float, ...]


def encode_description(xml: str) -> bytes:
    payload = xml.encode("utf-8")
    return _HEAD.pack(MAGIC, DESCRIPTION, len(payload)) + payload


def encode_samples(ages_ns: IntArray, values: Float32Array) -> bytes:
    """A packet of samples: ``ages_ns`` (n,) and ``values`` (n, C) float32."""
    count, channels = values.shape
    rows = np.empty(count, dtype=[("age", "<i8"), ("values", "<f4", (channels,))])
    rows["age"] = ages_ns
    rows["values"] = values
    payload = _COUNT.pack(channels, count) + rows.tobytes()
    return _HEAD.pack(MAGIC, SAMPLES, len(payload)) + payload


Record = DescriptionRecord | SampleRecord


def decode_packet(buffer: bytes | bytearray, start: int) -> tuple[list[Record], int] | None:
    """The records of the packet at ``start`` and where it ends; None for a partial packet;
    ``ProtocolError`` when no packet starts there."""
    if len(buffer) - start < _HEAD.size:
        if not MAGIC.startswith(bytes(buffer[start : start + 3])):
            raise ProtocolError("not an LSL packet")
        return None
    magic, kind, length = _HEAD.unpack_from(buffer, start)
    if magic != MAGIC or kind not in (DESCRIPTION, SAMPLES) or length > MAX_PAYLOAD:
        raise ProtocolError("not an LSL packet")
    begin = start + _HEAD.size
    end = begin + length
    if len(buffer) < end:
        return None
    payload = bytes(buffer[begin:end])
    if kind == DESCRIPTION:
        try:
            return [DescriptionRecord(payload.decode("utf-8"))], end
        except UnicodeDecodeError:
            raise ProtocolError("LSL description is not UTF-8") from None
    if length < _COUNT.size:
        raise ProtocolError("LSL samples packet too short")
    channels, count = _COUNT.unpack_from(payload)
    row = 8 + 4 * channels
    if length != _COUNT.size + row * count:
        raise ProtocolError("LSL samples packet of the wrong length")
    rows = np.frombuffer(
        payload, dtype=[("age", "<i8"), ("values", "<f4", (channels,))], count=count, offset=_COUNT.size
    )
    records: list[Record] = [SampleRecord(int(r["age"]), tuple(r["values"].tolist())) for r in rows]
    return records, end

"""XDF files (the Lab Streaming Layer's recordings, as LabRecorder writes them) to and from takes.

Writing: a take becomes one ``MoCap`` stream, laid out and described as an LSL stream of capd
(``capd.drivers.lsl.protocol``: float32 channels with the XDF MoCap meta-data), in the chunks
LabRecorder writes: the file header, the stream header, samples in chunks of at most
``SAMPLES_PER_CHUNK`` with every timestamp (the frame's host time in seconds, which is LSL's
clock on Linux), a clock offset every ``OFFSET_INTERVAL_S`` (zero: a take's frames are on the
recording host's clock already), a boundary chunk every ``BOUNDARY_INTERVAL_S`` and the stream
footer (first and last timestamp, sample count, the offsets). A take's raw device bytes and its
joints' Euler angles have no place in XDF and are left out.

Reading: the ``MoCap`` streams (or the one ``stream`` names) become a take. Each stream's
timestamps are moved onto the recorder's clock with its clock offsets (interpolated between
measurements); with several streams, frames follow the first stream's samples and the others
contribute their latest sample at or before each frame, invalid once older than two of their
sample periods. Any malformed file gives a ``FormatError`` naming it.
"""

from __future__ import annotations

import io
import os
import struct
import uuid
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import BinaryIO

import numpy as np

from capd.drivers.lsl import protocol as lp
from capd.errors import FormatError, ProtocolError
from capd.files import write_atomically
from capd.frame import Channel, FloatArray, RigLayout
from capd.takes.model import FrameBlock, TakeData, TakeHeader

MAGIC = b"XDF:"
FILE_HEADER, STREAM_HEADER, SAMPLES, CLOCK_OFFSET, BOUNDARY, STREAM_FOOTER = 1, 2, 3, 4, 5, 6
BOUNDARY_UUID = bytes.fromhex("43A546DCCBF5410FB30ED5467383CBE4")
SAMPLES_PER_CHUNK = 512
OFFSET_INTERVAL_S = 5.0
BOUNDARY_INTERVAL_S = 10.0
STREAM_ID = 1
_FORMATS = {"float32": "<f4", "double64": "<f8", "int8": "<i1", "int16": "<i2", "int32": "<i4", "int64": "<i8"}
_MAX_CHUNK = 1 << 31


def _varlen(value: int) -> bytes:
    if value < 1 << 8:
        return struct.pack("<BB", 1, value)
    if value < 1 << 32:
        return struct.pack("<BI", 4, value)
    return struct.pack("<BQ", 8, value)


def chunk(tag: int, content: bytes) -> bytes:
    """One XDF chunk: its length, its tag, its content."""
    return _varlen(len(content) + 2) + struct.pack("<H", tag) + content


def _xml(element: ET.Element) -> bytes:
    text: bytes = ET.tostring(element, encoding="utf-8", xml_declaration=False)
    return b'<?xml version="1.0"?>' + text


def _element(tag: str, values: dict[str, str]) -> ET.Element:
    element = ET.Element(tag)
    for key, value in values.items():
        ET.SubElement(element, key).text = value
    return element


def stream_header(data: TakeData, first_s: float) -> ET.Element:
    """The ``<info>`` of a take's stream, as an LSL outlet of capd would describe it."""
    header = data.header
    layout = header.layout
    families = sorted({str(d.get("family", "")) for d in header.devices if d.get("family")})
    info = _element(
        "info",
        {
            "name": layout.name,
            "type": lp.STREAM_TYPE,
            "channel_count": str(len(lp.rig_channels(layout))),
            "channel_format": "float32",
            "source_id": f"capd-take:{layout.name}",
            "nominal_srate": repr(float(header.rate_hz or 0.0)),
            "version": "1.1",
            "created_at": repr(first_s),
            "uid": str(uuid.uuid4()),
            "session_id": "default",
            "hostname": str(header.source.get("hostname", "")),
        },
    )
    info.append(lp.description(layout, ", ".join(families) or "capd", ", ".join(families) or "capd", 0.0))
    return info


def file_header(data: TakeData) -> bytes:
    """The magic and the file header chunk."""
    wall_ns = data.header.wall_start_ns
    when = datetime.fromtimestamp(wall_ns / 1e9, UTC) if wall_ns else datetime.now(UTC)
    return MAGIC + chunk(FILE_HEADER, _xml(_element("info", {"version": "1.0", "datetime": when.isoformat()})))


def stream_chunks(data: TakeData, stream_id: int = STREAM_ID, clock_offset_s: float = 0.0) -> Iterator[bytes]:
    """One take's stream: its header, samples, clock offsets, boundaries and footer."""
    frames = data.frames
    stamps = frames.t_host_ns / 1e9
    count = len(frames)
    first = float(stamps[0]) if count else 0.0
    sid = struct.pack("<I", stream_id)
    yield chunk(STREAM_HEADER, sid + _xml(stream_header(data, first)))
    packer = lp.RowPacker(data.header.layout)
    rows = np.empty(count, dtype=[("stamp_bytes", "u1"), ("stamp", "<f8"), ("values", "<f4", (packer.width,))])
    rows["stamp_bytes"] = 8
    rows["stamp"] = stamps
    values = rows["values"]
    for k in range(count):
        packer.pack_arrays(frames.positions[k], frames.rotations[k], frames.valid[k], frames.filled[k], values[k])
    offsets: list[float] = []
    next_offset = next_boundary = first
    for start in range(0, count, SAMPLES_PER_CHUNK):
        block = rows[start : start + SAMPLES_PER_CHUNK]
        if block["stamp"][0] >= next_offset:
            offsets.append(float(block["stamp"][0]))
            yield chunk(CLOCK_OFFSET, sid + struct.pack("<dd", offsets[-1], clock_offset_s))
            next_offset = offsets[-1] + OFFSET_INTERVAL_S
        yield chunk(SAMPLES, sid + _varlen(len(block)) + block.tobytes())
        if block["stamp"][-1] >= next_boundary + BOUNDARY_INTERVAL_S:
            yield chunk(BOUNDARY, BOUNDARY_UUID)
            next_boundary = float(block["stamp"][-1])
    if count and (not offsets or offsets[-1] < stamps[-1]):
        offsets.append(float(stamps[-1]))  # LabRecorder measures once more as it stops
        yield chunk(CLOCK_OFFSET, sid + struct.pack("<dd", offsets[-1], clock_offset_s))
    footer = _element(
        "info",
        {
            "first_timestamp": repr(first),
            "last_timestamp": repr(float(stamps[-1]) if count else 0.0),
            "sample_count": str(count),
        },
    )
    clock_offsets = ET.SubElement(footer, "clock_offsets")
    for time_s in offsets:
        offset = ET.SubElement(clock_offsets, "offset")
        ET.SubElement(offset, "time").text = repr(time_s)
        ET.SubElement(offset, "value").text = repr(clock_offset_s)
    yield chunk(STREAM_FOOTER, sid + _xml(footer))


def write_xdf(path: str | os.PathLike[str], data: TakeData, force: bool = False) -> None:
    """Write a take as an XDF file; an existing file is refused unless ``force``."""

    def write(handle: BinaryIO) -> None:
        handle.write(file_header(data))
        for part in stream_chunks(data):
            handle.write(part)

    write_atomically(path, write, force)


# ------------------------------------------------------------------------------------ reading


@dataclass
class XdfStream:
    """One stream of an XDF file as read: header, samples, clock offsets."""

    stream_id: int
    header: str
    info: lp.MocapStream
    stamps: list[FloatArray] = field(default_factory=list)
    values: list[FloatArray] = field(default_factory=list)
    clock_times: list[float] = field(default_factory=list)
    clock_values: list[float] = field(default_factory=list)

    def synced_stamps(self) -> FloatArray:
        stamps = np.concatenate(self.stamps) if self.stamps else np.zeros(0)
        if self.clock_times:
            stamps = stamps + np.interp(stamps, self.clock_times, self.clock_values)
        return stamps

    def samples(self) -> FloatArray:
        if not self.values:
            return np.zeros((0, self.info.channel_count))
        return np.concatenate(self.values).astype(np.float64)


class _Reader:
    def __init__(self, handle: BinaryIO, size: int, name: str) -> None:
        self.handle = handle
        self.size = size
        self.name = name

    def read(self, count: int) -> bytes:
        data = self.handle.read(count)
        if len(data) != count:
            raise FormatError(self.name, f"ends inside a chunk at byte {self.handle.tell()}")
        return data

    def varlen(self) -> int:
        width = self.read(1)[0]
        if width not in (1, 4, 8):
            raise FormatError(self.name, f"bad length field at byte {self.handle.tell() - 1}")
        return int.from_bytes(self.read(width), "little")


def _samples(content: bytes, stream: XdfStream, name: str) -> None:
    body = _Reader(io.BytesIO(content), len(content), name)
    count = body.varlen()
    fmt = _FORMATS.get(stream.info.channel_format)
    if fmt is None:
        raise FormatError(
            name, f"stream {stream.info.name!r}: channel format {stream.info.channel_format!r} is not numeric"
        )
    width = np.dtype(fmt).itemsize * stream.info.channel_count
    last = stream.stamps[-1][-1] if stream.stamps and len(stream.stamps[-1]) else 0.0
    period = 1.0 / stream.info.nominal_srate if stream.info.nominal_srate > 0 else 0.0
    start = body.handle.tell()
    if len(content) - start == count * (9 + width):  # LabRecorder and capd stamp every sample
        rows = np.frombuffer(
            content,
            dtype=[("bytes", "u1"), ("stamp", "<f8"), ("values", fmt, (width // np.dtype(fmt).itemsize,))],
            count=count,
            offset=start,
        )
        if np.all(rows["bytes"] == 8):
            stream.stamps.append(rows["stamp"].copy())
            stream.values.append(rows["values"].copy())
            return
    stamps = np.zeros(count)
    values = np.zeros((count, stream.info.channel_count), dtype=fmt)
    for k in range(count):
        if body.read(1) != b"\x00":
            last = struct.unpack("<d", body.read(8))[0]
        else:
            last += period
        stamps[k] = last
        values[k] = np.frombuffer(body.read(width), dtype=fmt)
    stream.stamps.append(stamps)
    stream.values.append(values)


def read_streams(path: str | os.PathLike[str]) -> list[XdfStream]:
    """Every numeric stream of an XDF file with its samples and clock offsets."""
    name = str(path)
    try:
        size = Path(path).stat().st_size
        handle = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as error:
        raise FormatError(name, f"cannot read: {error.strerror or error}") from None
    streams: dict[int, XdfStream] = {}
    with handle:
        reader = _Reader(handle, size, name)
        if handle.read(4) != MAGIC:
            raise FormatError(name, "is not an XDF file (no XDF: magic)")
        while handle.tell() < size:
            length = reader.varlen()
            if length < 2 or length > min(_MAX_CHUNK, size - handle.tell()):
                raise FormatError(name, f"chunk of impossible length {length} at byte {handle.tell()}")
            tag = struct.unpack("<H", reader.read(2))[0]
            content = reader.read(length - 2)
            if tag not in (STREAM_HEADER, SAMPLES, CLOCK_OFFSET, STREAM_FOOTER):
                continue
            if len(content) < 4:
                raise FormatError(name, f"chunk {tag} too short at byte {handle.tell()}")
            stream_id = struct.unpack_from("<I", content)[0]
            body = content[4:]
            if tag == STREAM_HEADER:
                try:
                    streams[stream_id] = XdfStream(stream_id, body.decode("utf-8"), lp.parse_info(body))
                except (ProtocolError, UnicodeDecodeError) as error:
                    raise FormatError(name, f"stream {stream_id}: {error}") from None
                continue
            stream = streams.get(stream_id)
            if stream is None:
                raise FormatError(name, f"chunk for stream {stream_id} before its header")
            if tag == SAMPLES and stream.info.channel_format != "string":
                _samples(body, stream, name)
            elif tag == CLOCK_OFFSET and len(body) >= 16:
                time_s, value = struct.unpack_from("<dd", body)
                stream.clock_times.append(time_s)
                stream.clock_values.append(value)
    return list(streams.values())


def _pick(streams: list[XdfStream], wanted: str | None, name: str) -> list[XdfStream]:
    names = ", ".join(f"{s.info.name!r} ({s.info.type})" for s in streams) or "none"
    if wanted is not None:
        picked = [s for s in streams if s.info.name == wanted]
        if not picked:
            raise FormatError(name, f"has no stream called {wanted!r} (streams: {names})")
    else:
        picked = [s for s in streams if s.info.type.lower() == lp.STREAM_TYPE.lower()]
        if not picked:
            raise FormatError(name, f"has no MoCap stream (streams: {names}); pick one with --stream")
    picked = [s for s in picked if s.info.objects]
    if not picked:
        raise FormatError(name, "its MoCap streams describe no positions (no PositionX/Y/Z channels)")
    return picked


def read_xdf(path: str | os.PathLike[str], stream: str | None = None) -> TakeData:
    """A take of an XDF file's MoCap streams (or of the stream called ``stream``)."""
    name = str(path)
    picked = _pick(read_streams(path), stream, name)
    leader = picked[0]
    times = leader.synced_stamps()
    count = len(times)
    objects = [(s, obj) for s in picked for obj in s.info.objects]
    block = FrameBlock.of_size(count, len(objects))
    block.t_host_ns = np.round(times * 1e9).astype(np.int64)
    channels = []
    for index, (source, obj) in enumerate(objects):
        channels.append(Channel(obj.name, obj.kind, obj.device or source.info.name, obj.device_channel or index))
        samples = source.samples()
        if source is leader:
            rows = np.arange(count)
            fresh = np.ones(count, dtype=bool)
        else:
            stamps = source.synced_stamps()
            rows = np.searchsorted(stamps, times, side="right") - 1
            period = 1.0 / source.info.nominal_srate if source.info.nominal_srate > 0 else 0.1
            fresh = (rows >= 0) & (times - stamps[np.maximum(rows, 0)] <= 2 * period)
            rows = np.maximum(rows, 0)
        if not len(samples):
            continue
        picked_rows = samples[rows]
        block.positions[:, index] = picked_rows[:, list(obj.position)] * obj.metres_per_unit
        values = [picked_rows[:, list(obj.position)]]
        if obj.orientation is not None:
            a, b, c, d = obj.orientation
            block.rotations[:, index] = picked_rows[:, [b, c, d, a]]
            values.append(block.rotations[:, index])
        valid = fresh & np.all(np.isfinite(np.concatenate(values, axis=1)), axis=1)
        if obj.valid is not None:
            valid &= picked_rows[:, obj.valid] > 0.5
        block.valid[:, index] = valid
        if obj.filled is not None:
            block.filled[:, index] = picked_rows[:, obj.filled] > 0.5
    block.positions[~block.valid] = 0.0
    block.rotations[~block.valid] = (0.0, 0.0, 0.0, 1.0)
    rate = leader.info.nominal_srate or None
    source_info = {
        "format": "xdf",
        "file": Path(path).name,
        "streams": [s.info.name for s in picked],
        "source_ids": [s.info.source_id for s in picked],
    }
    header = TakeHeader(RigLayout(leader.info.name or "xdf", channels), rate, 0, 0, source=source_info)
    return TakeData(header, block)

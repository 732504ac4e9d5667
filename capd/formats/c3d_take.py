"""A C3D file's contents as a take and back: points, orientations, analog, groups, events; no file I/O.

What goes where in the take (docs/take-format.md, "Takes converted from C3D"):

- points are marker channels; a point with an orientation in the file's ``ROTATION`` group is a
  sensor channel (position and orientation), and a rotation without a point of its label is a
  sensor channel of its own;
- ``EVENT`` (or the header's events) become the take's time markers (``TakeHeader.markers``);
- analog samples (force plates, EMG) are raw records of device ``c3d:analog``, one per chunk of
  frames, timed at the chunk's first frame: ``float32`` little-endian, sample after sample,
  channel after channel within a sample, the values as the file stored them;
- every group, as read, is ``source["c3d"]["parameters"]`` (values base64, Intel order), with
  the analog layout (``source["c3d"]["analog"]``) and the header's events, so writing the take as
  C3D gives back every group capd does not own, unchanged.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from capd.formats import c3d
from capd.formats.c3d_params import Parameters
from capd.frame import Channel, ChannelKind, RigLayout
from capd.takes.model import FrameBlock, RawRecord, TakeData, TakeHeader

ANALOG_DEVICE = "c3d:analog"
_ANALOG_FRAMES_PER_RECORD = 1024


def markers_to_take(data: c3d.MarkerData, name: str, offset: int = 0) -> TakeData:
    """A take of a C3D file: one channel per label, times from frame 0, everything else carried.

    ``offset``: the index of ``data``'s first frame in the file, when ``data`` is one chunk of it."""
    labels = list(data.labels)
    kinds = [ChannelKind.MARKER] * len(labels)
    rotations = data.rotations
    extra: list[int] = []
    if rotations is not None:
        for k, label in enumerate(rotations.labels):
            if label in labels:
                kinds[labels.index(label)] = ChannelKind.SENSOR
            else:
                extra.append(k)
                labels.append(label)
                kinds.append(ChannelKind.SENSOR)
    channels = [Channel(label, kind, "c3d", i) for i, (label, kind) in enumerate(zip(labels, kinds, strict=True))]
    frames, points = data.frame_count, data.marker_count
    block = FrameBlock.of_size(frames, len(channels))
    block.seq = np.arange(frames, dtype=np.int64) + data.first_frame + offset
    block.t_host_ns = np.round((offset + np.arange(frames)) * (1e9 / data.rate_hz)).astype(np.int64)
    block.positions[:, :points] = data.positions
    block.valid[:, :points] = data.valid
    block.filled[:, :points] = data.filled
    block.residual[:, :points] = data.residual
    if rotations is not None:
        for k, label in enumerate(rotations.labels):
            column = labels.index(label)
            block.rotations[:, column] = rotations.quaternions[:, k]
            if k in extra:
                block.positions[:, column] = rotations.positions[:, k]
                block.valid[:, column] = rotations.valid[:, k]
    carried: dict[str, Any] = {
        "parameters": (data.parameters or Parameters()).to_json(),
        "header_events": [{"label": e.label, "time_s": e.time_s, "displayed": e.displayed} for e in data.header_events],
    }
    raw: list[RawRecord] = []
    if data.analog is not None:
        carried["analog"] = analog_layout(data.analog)
        raw = analog_records(data.analog, block.t_host_ns)
    source = {
        "format": "c3d",
        "file": name,
        "first_frame": data.first_frame,
        "units": data.units_source,
        "metres_per_unit": data.metres_per_unit,
        "c3d": carried,
    }
    header = TakeHeader(RigLayout("c3d", channels), data.rate_hz, 0, 0, source=source, markers=list(data.events))
    return TakeData(header, block, raw)


def analog_layout(analog: c3d.Analog) -> dict[str, Any]:
    """What ``source["c3d"]["analog"]`` says of analog channels (the samples are raw records)."""
    return {
        "channels": analog.channel_count,
        "per_frame": analog.per_frame,
        "labels": analog.labels,
        "rate_hz": analog.rate_hz,
    }


def analog_records(analog: c3d.Analog, frame_times_ns: np.ndarray[Any, Any]) -> list[RawRecord]:
    """``analog``'s samples as raw records of frames ``frame_times_ns``, one per chunk of frames."""
    records = []
    for begin in range(0, len(frame_times_ns), _ANALOG_FRAMES_PER_RECORD):
        end = min(begin + _ANALOG_FRAMES_PER_RECORD, len(frame_times_ns))
        samples = analog.samples[begin * analog.per_frame : end * analog.per_frame]
        records.append(RawRecord(ANALOG_DEVICE, int(frame_times_ns[begin]), samples.astype("<f4").tobytes()))
    return records


def take_analog(data: TakeData, warnings: list[str]) -> c3d.Analog | None:
    """The analog channels a take converted from C3D carries, or None (a problem goes to ``warnings``)."""
    source = data.header.source
    return _analog(data, (source.get("c3d") or {}) if source.get("format") == "c3d" else {}, warnings)


def _analog(data: TakeData, carried: dict[str, Any], warnings: list[str]) -> c3d.Analog | None:
    layout = carried.get("analog")
    if not layout:
        return None
    channels, per_frame = int(layout["channels"]), int(layout["per_frame"])
    records = sorted((r for r in data.raw if r.device == ANALOG_DEVICE), key=lambda r: r.t_host_ns)
    samples = np.frombuffer(b"".join(r.data for r in records), dtype="<f4")
    expected = data.frame_count * per_frame * channels
    if samples.size != expected:
        warnings.append(
            f"the take holds {samples.size} analog values where its {data.frame_count} frames need "
            f"{expected}: the analog channels were not written"
        )
        return None
    return c3d.Analog(
        samples.reshape(-1, channels).copy(), per_frame, [str(v) for v in layout["labels"]], float(layout["rate_hz"])
    )


def take_to_markers(data: TakeData, rate_hz: float, warnings: list[str]) -> c3d.MarkerData:
    """Every channel's positions as C3D points, orientations as rotations, and what the take carried."""
    frames = data.frames
    source = data.header.source
    from_c3d = source.get("format") == "c3d"
    carried: dict[str, Any] = (source.get("c3d") or {}) if from_c3d else {}
    first_frame = int(source.get("first_frame", 1)) if from_c3d else 1
    parameters = Parameters.from_json(carried["parameters"]) if carried.get("parameters") else None
    names = data.header.layout.names
    oriented = [i for i, c in enumerate(data.header.layout.channels) if c.kind is not ChannelKind.MARKER]
    rotations = None
    if oriented:
        rotations = c3d.Rotations(
            [names[i] for i in oriented],
            frames.positions[:, oriented],
            frames.rotations[:, oriented],
            frames.valid[:, oriented],
        )
    header_events = [
        c3d.HeaderEvent(str(e["label"]), float(e["time_s"]), bool(e["displayed"]))
        for e in carried.get("header_events") or []
    ]
    return c3d.MarkerData(
        labels=names,
        rate_hz=rate_hz,
        positions=frames.positions,
        valid=frames.valid,
        residual=frames.residual,
        filled=frames.filled,
        first_frame=first_frame,
        metres_per_unit=float(source.get("metres_per_unit", 1.0)) if from_c3d else 1.0,
        analog=_analog(data, carried, warnings),
        rotations=rotations,
        parameters=parameters,
        events=list(data.header.markers),
        header_events=header_events,
    )

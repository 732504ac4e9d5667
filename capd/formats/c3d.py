"""C3D files, read and written by capd's own reader over numpy: points, analog, events, rotations.

Reading accepts every processor type (Intel, DEC, MIPS), integer or float storage, and what the
field's readers accept (BTK, ezc3d, Mokka): units in any case and padding (``'mm\\x00\\x00'``),
a header that disagrees with the parameters, a parameter section the ``c3d`` package rejects.
Where a file is inconsistent but readable, ``MarkerData.warnings`` says which value was taken;
a file that cannot be read is refused with one line (``FormatError``). Sizes the file declares
are checked against its length before anything is allocated. Data are read in chunks.

Which value wins where the header and parameters disagree (see docs/c3d.md):

- the scale: ``POINT:SCALE``, which the C3D specification defines as the scale to apply (the
  header holds a copy), as ezc3d does; the storage (integer or float) comes from whichever sign
  the data section's length agrees with;
- the point count and analog count: the header's (they lay out the data section), as BTK does;
- the first and last frame: ``TRIAL:ACTUAL_START_FIELD``/``ACTUAL_END_FIELD`` when present
  (32-bit, for long takes), then ``POINT:LONG_FRAMES``, then the header.

Points are converted to metres at this boundary (``POINT:UNITS`` mm, cm, m, in). A sample is
missing when its residual word is negative or its three coordinates are all zero. Analog samples
are kept as stored (before ``ANALOG:OFFSET``/``SCALE``/``GEN_SCALE``), so they are written back
unchanged; ``analog_values`` applies the scaling. Every group is kept (``MarkerData.parameters``)
and written back by ``write_c3d`` with its values, except the parameters capd owns (``OWNED``),
which are rewritten from the data.

Writing stores float points in millimetres, Intel order, atomically (a temporary file beside the
target, then ``os.replace``), and refuses an existing target unless forced. Orientations go to a
``ROTATION`` group with its own data section (as Vicon Nexus and ezc3d write them): per frame and
label a 4 × 4 homogeneous matrix, column-major, millimetres, then a residual (NaNs and -1 when
missing); docs/c3d.md describes the group. A take too long for the group's 16-bit
``DATA_START`` holds its orientations as axis points instead (``capd.formats.c3d_axes``).

How filled samples survive a round trip: C3D's own convention is that a residual of exactly 0
(with no camera bits) marks a modelled, interpolated sample. capd writes every filled sample that
way, writes every measured sample with a residual of at least one residual step, and records the
convention in ``CAPD:FILLED_MARK = "ZERO_RESIDUAL"``. On reading, samples count as filled only in
files that carry that parameter: many real files (the CMU takes, for one) store a zero residual
on every measured sample, so the convention alone would call them all filled.
"""

from __future__ import annotations

import dataclasses
import math
import os
import struct
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, BinaryIO

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from capd.errors import FormatError
from capd.files import write_atomically
from capd.formats import c3d_axes
from capd.formats.c3d_params import (
    CHAR,
    FLOAT,
    INT16,
    MIPS,
    PROCESSOR_NAMES,
    Group,
    Parameter,
    Parameters,
    floats_to_ieee,
    parse,
)
from capd.frame import BoolArray, FloatArray
from capd.takes.model import TimeMarker

METRES_PER_UNIT = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "in": 0.0254}
_UNIT_SPELLINGS = {
    spelling: unit
    for unit, spellings in {
        "mm": ("mm", "millimeter", "millimeters", "millimetre", "millimetres"),
        "cm": ("cm", "centimeter", "centimeters", "centimetre", "centimetres"),
        "m": ("m", "meter", "meters", "metre", "metres"),
        "in": ("in", "inch", "inches"),
    }.items()
    for spelling in spellings
}

FILLED_MARK_GROUP = "CAPD"
FILLED_MARK_PARAMETER = "FILLED_MARK"
FILLED_MARK_VALUE = "ZERO_RESIDUAL"

OWNED = {
    "POINT": {"USED", "SCALE", "RATE", "DATA_START", "FRAMES", "LONG_FRAMES", "UNITS", "LABELS", "DESCRIPTIONS"},
    "TRIAL": {"ACTUAL_START_FIELD", "ACTUAL_END_FIELD"},
}
"""Parameters ``write_c3d`` rewrites from the data (numbered continuations such as LABELS2 too).
The EVENT group is rewritten from ``events`` only when they differ from the file's; ROTATION and
CAPD groups are capd's; ANALOG:USED is set to 0 when the analog data are not carried, ANALOG:RATE
to the analog's rate when it changed (a take resampled)."""

_SMALLEST_RESIDUAL_STEP_MM = 0.01
_RESIDUAL_STEPS = 255  # the residual is one byte of the residual/camera word
_CHUNK_FRAMES = 4096
_LABELS_PER_PARAMETER = 255
_ROTATION_WORDS = 17  # a 4 x 4 matrix and a residual


@dataclass(frozen=True)
class Analog:
    """Analog channels as stored: (frames × per_frame, channels) values before offset and scale."""

    samples: npt.NDArray[np.float32]
    per_frame: int
    labels: list[str]
    rate_hz: float

    @property
    def channel_count(self) -> int:
        return int(self.samples.shape[1])


@dataclass(frozen=True)
class Rotations:
    """Orientations by label (``ROTATION`` group): (T, R, 3) metres, (T, R, 4) quaternions x y z w."""

    labels: list[str]
    positions: FloatArray
    quaternions: FloatArray
    valid: BoolArray


@dataclass(frozen=True)
class HeaderEvent:
    """One of the 18 events of a C3D header (older files keep gait events there): seconds from frame 1."""

    label: str
    time_s: float
    displayed: bool


@dataclass(frozen=True)
class MarkerData:
    """The markers of one C3D file (or of one take), in capd's conventions, with what else it holds.

    ``positions`` (T, N, 3) metres, ``valid`` (T, N), ``residual`` (T, N) metres (0 where
    missing), ``filled`` (T, N) for samples a gap fill produced. ``first_frame`` is the file's
    first frame number; ``units_source`` says where the length unit came from and
    ``metres_per_unit`` is the factor applied (points that are not lengths, such as Plug-in
    Gait's angle outputs, are recovered as ``positions / metres_per_unit``). ``parameters`` are
    the file's groups as read, ``events`` its ``EVENT`` group as time markers (seconds from the
    first frame), ``warnings`` the inconsistencies read past.
    """

    labels: list[str]
    rate_hz: float
    positions: FloatArray
    valid: BoolArray
    residual: FloatArray
    filled: BoolArray
    first_frame: int = 1
    units_source: str = "capd (metres)"
    metres_per_unit: float = 1.0
    analog: Analog | None = None
    rotations: Rotations | None = None
    parameters: Parameters | None = None
    events: list[TimeMarker] = field(default_factory=list)
    header_events: list[HeaderEvent] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        frames, markers = self.valid.shape
        if self.positions.shape != (frames, markers, 3):
            raise ValueError(f"positions {self.positions.shape} do not match valid {self.valid.shape}")
        if self.residual.shape != (frames, markers) or self.filled.shape != (frames, markers):
            raise ValueError("residual and filled must have the shape of valid")
        if len(self.labels) != markers:
            raise ValueError(f"{len(self.labels)} labels for {markers} markers")
        if self.analog is not None and self.analog.samples.shape[0] != frames * self.analog.per_frame:
            raise ValueError(f"{self.analog.samples.shape[0]} analog samples for {frames} frames")

    @property
    def frame_count(self) -> int:
        return int(self.valid.shape[0])

    @property
    def marker_count(self) -> int:
        return int(self.valid.shape[1])

    def index(self, label: str) -> int:
        """The column of marker ``label``; ValueError when absent."""
        return self.labels.index(label)

    def replace(self, **changes: Any) -> MarkerData:
        """A copy with some fields replaced (arrays are not copied)."""
        return dataclasses.replace(self, **changes)


# ---------------------------------------------------------------- reading


@dataclass
class _Layout:
    """Where everything is in a file, decided once from its header and parameters."""

    processor: int
    is_float: bool
    scale: float
    points: int
    analog_channels: int
    analog_per_frame: int
    first_frame: int
    frames: int
    data_start: int
    rate_hz: float

    @property
    def word_bytes(self) -> int:
        return 4 if self.is_float else 2

    @property
    def frame_words(self) -> int:
        return 4 * self.points + self.analog_channels * self.analog_per_frame

    @property
    def frame_bytes(self) -> int:
        return self.frame_words * self.word_bytes


def _header_numbers(header: bytes, processor: int) -> dict[str, Any]:
    order = ">" if processor == MIPS else "<"
    words = struct.unpack_from(f"{order}5H", header, 2)

    def floats(at: int, count: int) -> list[float]:
        return [float(v) for v in floats_to_ieee(header[at : at + 4 * count], processor)]

    return {
        "points": words[0],
        "analog_words": words[1],
        "first_frame": words[2],
        "last_frame": words[3],
        "scale": floats(12, 1)[0],
        "data_start": struct.unpack_from(f"{order}H", header, 16)[0],
        "analog_per_frame": struct.unpack_from(f"{order}H", header, 18)[0],
        "rate_hz": floats(20, 1)[0],
        "event_count": struct.unpack_from(f"{order}H", header, 300)[0],
        "event_times": floats(304, 18),
        "event_display": list(header[376:394]),
        "event_labels": [header[396 + 4 * i : 400 + 4 * i].decode("latin-1") for i in range(18)],
    }


def _units(parameters: Parameters) -> tuple[float, str]:
    param = parameters.get("POINT:UNITS")
    if param is None or param.type_code != CHAR or not param.string():
        return METRES_PER_UNIT["mm"], "default (no POINT:UNITS): mm"
    written = param.string()
    unit = _UNIT_SPELLINGS.get(written.lower())
    if unit is None:
        raise ValueError(f"POINT:UNITS {written!r} is not a length unit capd knows (mm, cm, m, in)")
    return METRES_PER_UNIT[unit], f"POINT:UNITS {unit!r}"


def _strings(parameters: Parameters, group: str, name: str, count: int) -> list[str]:
    """A label list split over NAME, NAME2, NAME3, ... as long files do."""
    found: list[str] = []
    for suffix in ["", *(str(k) for k in range(2, 100))]:
        param = parameters.get(f"{group}:{name}{suffix}")
        if param is None or param.type_code != CHAR or len(found) >= count:
            break
        found.extend(param.strings())
    return found[:count]


def _labels(parameters: Parameters, group: str, count: int, default: str) -> list[str]:
    labels = _strings(parameters, group, "LABELS", count)
    labels.extend(f"{default}{i + 1}" for i in range(len(labels), count))
    return labels


def _number(parameters: Parameters, key: str) -> float | None:
    param = parameters.get(key)
    if param is None or param.type_code == CHAR or param.count == 0:
        return None
    return param.number()


def _field(parameters: Parameters, key: str) -> int | None:
    """A 32-bit frame number stored as two unsigned 16-bit halves (TRIAL:ACTUAL_*_FIELD)."""
    param = parameters.get(key)
    if param is None or param.type_code != INT16 or param.count < 2:
        return None
    low, high = param.unsigned()[:2]
    return high << 16 | low


def _layout(header: dict[str, Any], parameters: Parameters, processor: int, size: int, warnings: list[str]) -> _Layout:
    data_start = int(header["data_start"])
    param_start = _number(parameters, "POINT:DATA_START")
    if data_start < 2 and param_start is not None:
        data_start = int(param_start) & 0xFFFF
    if data_start < 2:
        raise ValueError("the header gives no data start block")
    points = int(header["points"])
    used = _number(parameters, "POINT:USED")
    if used is not None and int(used) & 0xFFFF != points:
        warnings.append(f"header has {points} points, POINT:USED {int(used)}: the header's count was taken")
    per_frame = int(header["analog_per_frame"])
    analog_channels = int(header["analog_words"]) // per_frame if per_frame else 0
    analog_used = _number(parameters, "ANALOG:USED")
    if analog_used is not None and int(analog_used) != analog_channels:
        warnings.append(
            f"header has {analog_channels} analog channels, ANALOG:USED {int(analog_used)}: "
            "the header's count was taken"
        )
    rate = float(header["rate_hz"])
    param_rate = _number(parameters, "POINT:RATE")
    if param_rate is not None and param_rate > 0 and not math.isclose(param_rate, rate, rel_tol=1e-6):
        warnings.append(f"header rate {rate:g} Hz, POINT:RATE {param_rate:g} Hz: POINT:RATE was taken")
        rate = param_rate
    if not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"the frame rate {rate} is not a positive number")
    first, last = int(header["first_frame"]), int(header["last_frame"])
    start_field = _field(parameters, "TRIAL:ACTUAL_START_FIELD")
    end_field = _field(parameters, "TRIAL:ACTUAL_END_FIELD")
    if start_field is not None and end_field is not None and end_field >= start_field > 0:
        first, last = start_field, end_field
    else:
        long_frames = _number(parameters, "POINT:LONG_FRAMES")
        if last == 0xFFFF and long_frames is not None and long_frames > 0:
            last = first + int(long_frames) - 1
    frames = last - first + 1
    if frames < 0:
        raise ValueError(f"last frame {last} is before first frame {first}")
    header_scale = float(header["scale"])
    param_scale = _number(parameters, "POINT:SCALE")
    if param_scale is not None and not (math.isfinite(param_scale) and param_scale) and header_scale:
        warnings.append(f"POINT:SCALE is {param_scale:g}: the header's scale {header_scale:g} was taken")
        param_scale = None
    scale = header_scale if param_scale is None else param_scale
    words = 4 * points + analog_channels * per_frame
    available = max(0, size - (data_start - 1) * 512)
    if param_scale is not None and (param_scale < 0) != (header_scale < 0) and words and frames:
        fits_float = frames * words * 4 <= available
        scale = -abs(param_scale) if fits_float else abs(param_scale)
        warnings.append(
            f"header scale {header_scale:g}, POINT:SCALE {param_scale:g}: "
            f"{'float' if fits_float else 'integer'} storage taken (the data section's length fits it)"
        )
    elif param_scale is not None and not math.isclose(abs(param_scale), abs(header_scale), rel_tol=1e-6):
        warnings.append(
            f"header scale {header_scale:g}, POINT:SCALE {param_scale:g}: POINT:SCALE taken "
            "(the C3D specification defines the scale there; the header holds a copy)"
        )
    if scale == 0 or not math.isfinite(scale):
        raise ValueError(f"the point scale {scale} is not usable")
    layout = _Layout(
        processor, scale < 0, abs(scale), points, analog_channels, per_frame, first, frames, data_start, rate
    )
    held = available // layout.frame_bytes if layout.frame_bytes else 0
    if frames > held:
        stated = _point_frames(parameters)
        if stated is not None and stated <= held and (held - stated) * layout.frame_bytes < 512:
            warnings.append(
                f"the header gives {frames} frames, POINT:FRAMES {stated}: POINT:FRAMES was taken "
                "(the data section ends there)"
            )
            layout.frames = stated
        elif not layout.frame_bytes:
            raise ValueError(f"declares {frames} frames but no points and no analog channels")
        else:
            raise ValueError(f"truncated: the header promises {frames} frames, the file holds {held}")
    return layout


def _point_frames(parameters: Parameters) -> int | None:
    """POINT:FRAMES, unsigned (a 16-bit count), when the file states it."""
    param = parameters.get("POINT:FRAMES")
    if param is None or param.type_code == CHAR or param.count == 0:
        return None
    return int(param.unsigned()[0]) if param.type_code == INT16 else int(param.number())


class C3DReader:
    """An open C3D file: its layout, labels and parameters, and its frames in chunks."""

    def __init__(self, handle: BinaryIO, size: int) -> None:
        self.handle = handle
        self.size = size
        self.warnings: list[str] = []
        header = handle.read(512)
        if len(header) < 512 or header[1] != 0x50:
            raise ValueError("not a C3D file (no C3D key in the header)")
        parameter_block = header[0]
        if parameter_block < 2:
            raise ValueError(f"the header points at parameter block {parameter_block}")
        handle.seek((parameter_block - 1) * 512)
        first_block = handle.read(512)
        if len(first_block) < 4:
            raise ValueError("the parameter section is missing")
        processor = first_block[3]
        if processor not in PROCESSOR_NAMES:
            raise ValueError(f"unknown processor type {processor} (expected 84 Intel, 85 DEC or 86 MIPS)")
        numbers = _header_numbers(header, processor)
        self.header = numbers
        section_end = (numbers["data_start"] - 1) * 512 if numbers["data_start"] > parameter_block else size
        declared_end = (parameter_block - 1 + first_block[2]) * 512
        if first_block[2] and declared_end != section_end and declared_end < section_end:
            self.warnings.append(
                f"the parameter section declares {first_block[2]} blocks, the data start at block "
                f"{numbers['data_start']}: the section was read up to the data"
            )
        section_end = max(section_end, (parameter_block - 1) * 512 + 512)
        handle.seek((parameter_block - 1) * 512)
        section = handle.read(min(section_end, size) - (parameter_block - 1) * 512)
        self.parameters, self.processor = parse(section, self.warnings)
        self.layout = _layout(numbers, self.parameters, processor, size, self.warnings)
        self.metres_per_unit, self.units_source = _units(self.parameters)
        self.labels = _labels(self.parameters, "POINT", self.layout.points, "point")
        self.filled_marked = self._filled_marked()

    def _filled_marked(self) -> bool:
        param = self.parameters.get(f"{FILLED_MARK_GROUP}:{FILLED_MARK_PARAMETER}")
        return param is not None and param.type_code == CHAR and param.string() == FILLED_MARK_VALUE

    def _words(self, raw: bytes, count: int) -> npt.NDArray[np.float32]:
        layout = self.layout
        if layout.is_float:
            return floats_to_ieee(raw, layout.processor).reshape(count, layout.frame_words)
        dtype = ">i2" if layout.processor == MIPS else "<i2"
        return np.frombuffer(raw, dtype=dtype).astype(np.float32).reshape(count, layout.frame_words)

    def chunks(self, chunk_frames: int = _CHUNK_FRAMES) -> Iterator[tuple[int, npt.NDArray[np.float32]]]:
        """``(first frame index, words (k, frame_words))`` chunk after chunk, in file order."""
        layout = self.layout
        self.handle.seek((layout.data_start - 1) * 512)
        for begin in range(0, layout.frames, chunk_frames):
            count = min(chunk_frames, layout.frames - begin)
            raw = self.handle.read(count * layout.frame_bytes)
            if len(raw) != count * layout.frame_bytes:
                held = begin + len(raw) // layout.frame_bytes
                raise ValueError(f"truncated: the header promises {layout.frames} frames, the file holds {held}")
            yield begin, self._words(raw, count)

    def points(self, words: npt.NDArray[np.float32]) -> tuple[FloatArray, BoolArray, FloatArray, BoolArray]:
        """Positions (metres), valid, residual (metres) and filled of a chunk's words."""
        layout = self.layout
        block = words[:, : 4 * layout.points].reshape(len(words), layout.points, 4).astype(np.float64)
        coordinates = block[:, :, :3] * (1.0 if layout.is_float else layout.scale)
        word = np.round(block[:, :, 3])
        word = np.clip(np.where(np.isfinite(word), word, -1.0), -32768, 65535)  # a 16-bit word, however stored
        word_int: npt.NDArray[np.int64] = word.astype(np.int64)
        word_int = np.where(word_int > 32767, word_int - 65536, word_int)  # an unsigned reading of a negative word
        finite = np.all(np.isfinite(coordinates), axis=2)
        valid = (word_int >= 0) & finite & np.any(coordinates != 0, axis=2)
        residual_steps = word_int & 0xFF
        positions = np.where(valid[:, :, None], coordinates * self.metres_per_unit, 0.0)
        residual = np.where(valid, residual_steps * layout.scale * self.metres_per_unit, 0.0)
        filled = valid & (residual_steps == 0) & ((word_int >> 8) & 0x7F == 0) & self.filled_marked
        return positions, valid, residual, filled

    def analog(self, words: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        layout = self.layout
        samples = words[:, 4 * layout.points :].reshape(-1, layout.analog_channels)
        fmt = self.parameters.get("ANALOG:FORMAT")
        if not layout.is_float and fmt is not None and fmt.type_code == CHAR and fmt.string().upper() == "UNSIGNED":
            samples = np.where(samples < 0, samples + 65536, samples)
        return samples.astype(np.float32)

    def rotations(self) -> Rotations | None:
        group = self.parameters.group("ROTATION")
        if group is None:
            return None
        used, start = group.get("USED"), group.get("DATA_START")
        if used is None or start is None or CHAR in (used.type_code, start.type_code):
            self.warnings.append("a ROTATION group without USED or DATA_START: its data were not read")
            return None
        count = int(used.number(0))
        if count <= 0:
            return None
        ratio_param = group.get("RATIO")
        ratio = int(ratio_param.number(1)) if ratio_param is not None and ratio_param.type_code != CHAR else 1
        ratio = max(ratio, 1)
        frames = self.layout.frames
        frame_bytes = ratio * count * _ROTATION_WORDS * 4
        offset = ((int(start.unsigned()[0]) if start.type_code == INT16 else int(start.number())) - 1) * 512
        if offset < 0 or offset + frames * frame_bytes > self.size:
            self.warnings.append("the ROTATION data run past the end of the file: they were not read")
            return None
        labels = _labels(self.parameters, "ROTATION", count, "rotation")
        positions = np.zeros((frames, count, 3))
        quaternions = np.zeros((frames, count, 4))
        quaternions[:, :, 3] = 1.0
        valid = np.zeros((frames, count), dtype=bool)
        self.handle.seek(offset)
        for begin in range(0, frames, _CHUNK_FRAMES):
            k = min(_CHUNK_FRAMES, frames - begin)
            raw = self.handle.read(k * frame_bytes)
            words = floats_to_ieee(raw, self.processor).reshape(k, ratio, count, _ROTATION_WORDS)[:, 0]
            matrices = words[:, :, :16].reshape(k, count, 4, 4).transpose(0, 1, 3, 2).astype(np.float64)
            ok = (words[:, :, 16] >= 0) & np.all(np.isfinite(matrices), axis=(2, 3))
            rows = slice(begin, begin + k)
            positions[rows] = np.where(ok[:, :, None], matrices[:, :, :3, 3] * self.metres_per_unit, 0.0)
            rotation = matrices[:, :, :3, :3][ok]
            if len(rotation):
                part = quaternions[rows]
                part[ok] = Rotation.from_matrix(rotation).as_quat()
                quaternions[rows] = part
            valid[rows] = ok
        if ratio > 1:
            self.warnings.append(f"ROTATION holds {ratio} samples a frame: the first of each frame was read")
        return Rotations(labels, positions, quaternions, valid)


def events_of(parameters: Parameters, first_frame: int, rate_hz: float) -> list[TimeMarker]:
    """The ``EVENT`` group as time markers in seconds from the first frame, in time order.

    A marker's name is the event's context and label (``"Left Foot Strike"``)."""
    group = parameters.group("EVENT") or parameters.group("EVENTS")
    if group is None:
        return []
    used = group.get("USED")
    count = int(used.number(0)) if used is not None and used.type_code != CHAR else 0
    times_param = group.get("TIMES")
    if count <= 0 or times_param is None or times_param.type_code == CHAR:
        return []
    times = times_param.numbers()
    labels = _strings(parameters, group.name, "LABELS", count)
    contexts = _strings(parameters, group.name, "CONTEXTS", count)
    start_s = (first_frame - 1) / rate_hz
    markers = []
    for k in range(min(count, len(times) // 2)):
        label = labels[k] if k < len(labels) else f"event{k + 1}"
        context = contexts[k] if k < len(contexts) else ""
        name = f"{context} {label}".strip()
        markers.append(TimeMarker(name, float(times[2 * k] * 60 + times[2 * k + 1]) - start_s))
    return sorted(markers, key=lambda m: m.time_s)


def file_events(
    parameters: Parameters, header_events: list[HeaderEvent], first_frame: int, rate_hz: float
) -> list[TimeMarker]:
    """A file's events as time markers: its ``EVENT`` group, or its header's events without one."""
    markers = events_of(parameters, first_frame, rate_hz)
    if markers or parameters.group("EVENT") is not None:
        return markers
    start_s = (first_frame - 1) / rate_hz
    return sorted((TimeMarker(e.label, e.time_s - start_s) for e in header_events), key=lambda m: m.time_s)


MODEL_OUTPUT_LISTS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")
"""POINT parameters in which Vicon and other modelling software list the points that are not markers."""


def model_outputs(data: MarkerData) -> set[int]:
    """Columns of points a model computed that are not positions (angles, forces, moments, ...)."""
    if data.parameters is None:
        return set()
    names: set[str] = set()
    for key in MODEL_OUTPUT_LISTS:
        param = data.parameters.get(f"POINT:{key}")
        if param is not None and param.type_code == CHAR:
            names.update(param.strings())
    return {i for i, label in enumerate(data.labels) if label in names}


def seen_in_every_frame(data: MarkerData) -> MarkerData:
    """The markers of ``data`` valid in every frame, model outputs left out, as a take of their own
    (no analog, no rotations): the gap-free part of a real take, against which fills and the
    simulated studio are measured."""
    outputs = model_outputs(data)
    keep = [i for i in range(data.marker_count) if data.valid[:, i].all() and i not in outputs]
    return data.replace(
        labels=[data.labels[i] for i in keep],
        positions=data.positions[:, keep],
        valid=data.valid[:, keep],
        residual=data.residual[:, keep],
        filled=data.filled[:, keep],
        analog=None,
        rotations=None,
    )


def analog_values(data: MarkerData) -> npt.NDArray[np.float64]:
    """The analog samples in their units: (stored − ANALOG:OFFSET) × ANALOG:SCALE × ANALOG:GEN_SCALE."""
    if data.analog is None:
        return np.zeros((data.frame_count, 0))
    offsets, gains = analog_calibration(data.parameters, data.analog.channel_count)
    return np.asarray((data.analog.samples - offsets) * gains, dtype=np.float64)


def analog_calibration(
    parameters: Parameters | None, channels: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Per analog channel, ANALOG:OFFSET and ANALOG:SCALE × ANALOG:GEN_SCALE (value = (stored − offset) × gain)."""
    parameters = parameters or Parameters()

    def per_channel(name: str, default: float, unsigned: bool = False) -> npt.NDArray[np.float64]:
        values: list[float] = []
        for suffix in ["", *(str(k) for k in range(2, 100))]:
            param = parameters.get(f"ANALOG:{name}{suffix}")
            if param is None or param.type_code == CHAR or len(values) >= channels:
                break
            values.extend(param.unsigned() if unsigned else param.numbers())
        values.extend([default] * (channels - len(values)))
        return np.asarray(values[:channels], dtype=np.float64)

    fmt = parameters.get("ANALOG:FORMAT")
    unsigned = fmt is not None and fmt.type_code == CHAR and fmt.string().upper() == "UNSIGNED"
    offsets = per_channel("OFFSET", 0.0, unsigned)
    gains = per_channel("SCALE", 1.0) * (_number(parameters, "ANALOG:GEN_SCALE") or 1.0)
    return offsets, gains


def _header_events(header: dict[str, Any]) -> list[HeaderEvent]:
    count = min(int(header["event_count"]), 18)
    return [
        HeaderEvent(
            header["event_labels"][k].replace("\x00", " ").strip(),
            header["event_times"][k],
            bool(header["event_display"][k]),
        )
        for k in range(count)
    ]


_UNREADABLE = (ValueError, struct.error, IndexError, OverflowError, MemoryError)


class C3DStream:
    """A C3D file opened for reading chunk by chunk: ``head`` holds everything but the frames
    (no frames), ``chunks()`` the frames in order. FormatError naming the file for anything
    unreadable, when opened or while reading."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.name = str(path)
        if not os.path.isfile(path) and os.path.exists(path):
            raise FormatError(self.name, "is not a regular file")
        try:
            self.handle: BinaryIO = open(path, "rb")  # noqa: SIM115 - closed by close()
        except OSError as error:
            raise FormatError(self.name, f"cannot read: {error.strerror or error}") from error
        try:
            size = os.fstat(self.handle.fileno()).st_size
            if size < 1024:
                raise FormatError(self.name, f"not a C3D file (only {size} bytes)")
            self.reader = C3DReader(self.handle, size)
            with np.errstate(invalid="ignore", over="ignore"):
                self.rotations = self.reader.rotations()
            self.axes = None if self.rotations is not None else self._axis_columns()
            self.head = self._head()
        except FormatError:
            self.close()
            raise
        except OSError as error:
            self.close()
            raise FormatError(self.name, f"cannot read: {error.strerror or error}") from error
        except _UNREADABLE as error:
            self.close()
            raise FormatError(self.name, f"not a readable C3D file: {error}") from error

    @property
    def frame_count(self) -> int:
        return self.reader.layout.frames

    def _axis_columns(self) -> c3d_axes.AxisColumns | None:
        """Where the orientations written as axis points are, when ``CAPD:ORIENTED`` says so."""
        param = self.reader.parameters.get(f"{c3d_axes.ORIENTED_GROUP}:{c3d_axes.ORIENTED_PARAMETER}")
        if param is None or param.type_code != CHAR:
            return None
        return c3d_axes.AxisColumns.find(self.reader.labels, param.strings(), self.reader.warnings)

    def _head(self) -> MarkerData:
        reader, layout = self.reader, self.reader.layout
        analog = None
        if layout.analog_channels:
            rate = _number(reader.parameters, "ANALOG:RATE") or layout.rate_hz * layout.analog_per_frame
            labels = _labels(reader.parameters, "ANALOG", layout.analog_channels, "analog")
            analog = Analog(
                np.zeros((0, layout.analog_channels), dtype=np.float32), layout.analog_per_frame, labels, rate
            )
        header_events = _header_events(reader.header)
        labels, rotations = reader.labels, self.rotations
        if self.axes is not None:
            labels = [labels[i] for i in self.axes.kept]
            count = len(self.axes.names)
            rotations = Rotations(
                self.axes.names, np.zeros((0, count, 3)), np.zeros((0, count, 4)), np.zeros((0, count), dtype=bool)
            )
        empty = np.zeros((0, len(labels)))
        return MarkerData(
            labels=labels,
            rate_hz=layout.rate_hz,
            positions=np.zeros((0, len(labels), 3)),
            valid=empty.astype(bool),
            residual=empty,
            filled=empty.astype(bool),
            first_frame=layout.first_frame,
            units_source=reader.units_source,
            metres_per_unit=reader.metres_per_unit,
            analog=analog,
            rotations=None if rotations is None else rows_of_rotations(rotations, slice(0, 0)),
            parameters=reader.parameters,
            events=file_events(reader.parameters, header_events, layout.first_frame, layout.rate_hz),
            header_events=header_events,
            warnings=reader.warnings,
        )

    def chunks(self, chunk_frames: int = _CHUNK_FRAMES) -> Iterator[MarkerData]:
        """The frames as ``MarkerData`` of at most ``chunk_frames`` frames each, in order."""
        reader, head = self.reader, self.head
        try:
            for begin, words in reader.chunks(chunk_frames):
                rows = slice(begin, begin + len(words))
                with np.errstate(invalid="ignore", over="ignore"):  # NaN or huge words: missing samples
                    positions, valid, residual, filled = reader.points(words)
                    samples = None if head.analog is None else reader.analog(words)
                analog = None
                if head.analog is not None and samples is not None:
                    analog = dataclasses.replace(head.analog, samples=samples)
                rotations = None if self.rotations is None else rows_of_rotations(self.rotations, rows)
                if self.axes is not None:
                    rotations = Rotations(self.axes.names, *self.axes.orientations(positions, valid))
                    kept = self.axes.kept
                    positions, valid, residual, filled = (
                        positions[:, kept],
                        valid[:, kept],
                        residual[:, kept],
                        filled[:, kept],
                    )
                yield head.replace(
                    positions=positions,
                    valid=valid,
                    residual=residual,
                    filled=filled,
                    analog=analog,
                    rotations=rotations,
                )
        except OSError as error:
            raise FormatError(self.name, f"cannot read: {error.strerror or error}") from error
        except _UNREADABLE as error:
            raise FormatError(self.name, f"not a readable C3D file: {error}") from error

    def close(self) -> None:
        self.handle.close()

    def __enter__(self) -> C3DStream:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


def rows_of_rotations(rotations: Rotations, rows: slice) -> Rotations:
    return Rotations(rotations.labels, rotations.positions[rows], rotations.quaternions[rows], rotations.valid[rows])


def concatenate(head: MarkerData, chunks: Iterable[MarkerData]) -> MarkerData:
    """Chunks of one take (``head`` when there are none) as one ``MarkerData``."""
    parts = list(chunks)
    if not parts:
        return head
    analog = head.analog
    if analog is not None:
        samples = np.concatenate([p.analog.samples for p in parts if p.analog is not None])
        analog = dataclasses.replace(analog, samples=samples)
    rotations = head.rotations
    if rotations is not None:
        pieces = [p.rotations for p in parts if p.rotations is not None]
        rotations = Rotations(
            rotations.labels,
            np.concatenate([r.positions for r in pieces]),
            np.concatenate([r.quaternions for r in pieces]),
            np.concatenate([r.valid for r in pieces]),
        )
    return head.replace(
        positions=np.concatenate([p.positions for p in parts]),
        valid=np.concatenate([p.valid for p in parts]),
        residual=np.concatenate([p.residual for p in parts]),
        filled=np.concatenate([p.filled for p in parts]),
        analog=analog,
        rotations=rotations,
    )


def read_c3d(path: str | os.PathLike[str], progress: Callable[[int, int], None] | None = None) -> MarkerData:
    """Read a C3D file; FormatError naming the file for anything unreadable. ``progress`` is
    told ``(frames read, frames)`` chunk by chunk."""
    with C3DStream(path) as stream:
        if progress is None:
            return concatenate(stream.head, stream.chunks())
        told = progress

        def counted() -> Iterator[MarkerData]:
            done = 0
            for chunk in stream.chunks():
                yield chunk
                done += chunk.frame_count
                told(done, stream.frame_count)

        return concatenate(stream.head, counted())


# ---------------------------------------------------------------- writing


def largest_residual_mm(data: MarkerData) -> float:
    return float(np.max(data.residual[data.valid], initial=0.0)) * 1e3


def _residual_step_mm(data: MarkerData, largest_mm: float) -> float:
    """The file's own scale when its residuals still fit it (so they come back as they were read)."""
    own = None if data.parameters is None else _number(data.parameters, "POINT:SCALE")
    if own is not None and data.metres_per_unit > 0:
        own_mm = abs(own) * data.metres_per_unit * 1e3
        if own_mm > 0 and largest_mm <= own_mm * _RESIDUAL_STEPS:
            return own_mm
    return max(_SMALLEST_RESIDUAL_STEP_MM, largest_mm / _RESIDUAL_STEPS)


def _set_strings(group: Group, name: str, values: list[str], description: str) -> None:
    """NAME, NAME2, NAME3, ... of at most 255 strings each (C3D's dimension limit)."""
    for key in [k for k in group.parameters if k == name or (k.startswith(name) and k[len(name) :].isdigit())]:
        del group.parameters[key]
    chunks = [values[i : i + _LABELS_PER_PARAMETER] for i in range(0, len(values), _LABELS_PER_PARAMETER)] or [[]]
    for k, part in enumerate(chunks):
        group.set(Parameter.of_strings(name if k == 0 else f"{name}{k + 1}", part, description))


def _field_param(name: str, frame: int) -> Parameter:
    halves = [frame & 0xFFFF, frame >> 16]
    return Parameter(name, INT16, (2,), np.asarray(halves, dtype="<u2").tobytes(), "frame number: low, high 16 bits")


def _events_group(data: MarkerData, parameters: Parameters) -> None:
    events, first_frame, rate_hz = data.events, data.first_frame, data.rate_hz
    if events == file_events(parameters, data.header_events, first_frame, rate_hz):
        return
    for name in ("EVENT", "EVENTS"):
        parameters.groups.pop(name, None)
    if not events:
        return
    group = parameters.ensure("EVENT", "events (written by capd from the take's time markers)")
    contexts, labels = [], []
    for marker in events:
        context, _, rest = marker.name.partition(" ")
        if context in ("Left", "Right", "General") and rest:
            contexts.append(context)
            labels.append(rest)
        else:  # no context: the name comes back as it was
            contexts.append("")
            labels.append(marker.name)
    start_s = (first_frame - 1) / rate_hz
    times = np.zeros((len(events), 2), dtype="<f4")
    times[:, 1] = [m.time_s + start_s for m in events]
    group.set(Parameter.of_number("USED", INT16, len(events), "number of events"))
    _set_strings(group, "CONTEXTS", contexts, "event contexts")
    _set_strings(group, "LABELS", labels, "event labels")
    _set_strings(group, "DESCRIPTIONS", [""] * len(events), "event descriptions")
    group.set(Parameter("TIMES", FLOAT, (2, len(events)), times.tobytes(), "minutes, seconds"))


def _output_parameters(data: MarkerData, frames: int, step_mm: float, oriented: list[str]) -> Parameters:
    parameters = data.parameters.copy() if data.parameters is not None else Parameters()
    carried = parameters.group(c3d_axes.ORIENTED_GROUP)
    stale_axes = carried is not None and carried.parameters.pop(c3d_axes.ORIENTED_PARAMETER, None) is not None
    point = parameters.ensure("POINT", "3-D point parameters")
    source_labels = _labels(parameters, "POINT", data.marker_count, "point") if data.parameters else []
    last = data.first_frame + frames - 1
    point.set(Parameter.of_number("USED", INT16, data.marker_count, "number of points"))
    point.set(Parameter.of_number("SCALE", FLOAT, -step_mm, "negative: float storage; residual step"))
    point.set(Parameter.of_number("RATE", FLOAT, data.rate_hz, "frames per second"))
    point.set(Parameter.of_number("DATA_START", INT16, 0, "first block of the data"))
    frames_word = np.asarray([min(frames, 0xFFFF)], dtype="<u2").tobytes()
    point.set(Parameter("FRAMES", INT16, (), frames_word, "number of frames"))
    point.parameters.pop("LONG_FRAMES", None)
    if frames > 0xFFFF:
        point.set(Parameter.of_number("LONG_FRAMES", FLOAT, frames, "number of frames (long take)"))
    point.set(Parameter.of_string("UNITS", "mm", "length unit"))
    if source_labels != data.labels or stale_axes:  # the file's own labels and descriptions stay as they were
        _set_strings(point, "LABELS", data.labels, "point labels")
        _set_strings(point, "DESCRIPTIONS", [""] * data.marker_count, "point descriptions")
    trial = parameters.group("TRIAL")
    if trial is not None or frames > 0xFFFF or last > 0xFFFF:
        trial = parameters.ensure("TRIAL", "trial parameters")
        trial.set(_field_param("ACTUAL_START_FIELD", data.first_frame))
        trial.set(_field_param("ACTUAL_END_FIELD", last))
    analog = parameters.group("ANALOG")
    if data.analog is None and analog is not None:
        analog.set(Parameter.of_number("USED", INT16, 0, "number of analog channels"))
    elif data.analog is not None and analog is not None and _number(parameters, "ANALOG:RATE") != data.analog.rate_hz:
        analog.set(Parameter.of_number("RATE", FLOAT, data.analog.rate_hz, "analog samples per second"))  # resampled
    _events_group(data, parameters)
    parameters.groups.pop("ROTATION", None)
    capd = parameters.ensure(FILLED_MARK_GROUP, "capd conventions")
    capd.set(Parameter.of_string(FILLED_MARK_PARAMETER, FILLED_MARK_VALUE, "filled samples: residual 0"))
    if oriented:
        capd.set(Parameter.of_strings(c3d_axes.ORIENTED_PARAMETER, oriented, "orientations as points NAME_X, _Y, _Z"))
    return parameters


def _rotation_group(parameters: Parameters, rotations: Rotations, rate_hz: float, start_block: int) -> None:
    group = parameters.ensure("ROTATION", "orientations: 4 x 4 matrices (mm), then a residual")
    group.set(Parameter.of_number("USED", INT16, len(rotations.labels), "number of rotations"))
    group.set(
        Parameter(
            "DATA_START", INT16, (), np.asarray([start_block], dtype="<u2").tobytes(), "first block of the rotations"
        )
    )
    group.set(Parameter.of_number("RATE", FLOAT, rate_hz, "rotations per second"))
    group.set(Parameter.of_number("RATIO", INT16, 1, "rotations per point frame"))
    _set_strings(group, "LABELS", rotations.labels, "rotation labels")


def _frame_words(data: MarkerData, step_mm: float) -> npt.NDArray[np.float32]:
    valid, filled = data.valid, data.filled
    count = valid.shape[0]
    steps = np.clip(np.round(data.residual * 1e3 / step_mm), 1, _RESIDUAL_STEPS)
    residual = np.where(valid, np.where(filled, 0.0, steps), -1.0)
    points = np.zeros((count, data.marker_count, 4), dtype=np.float32)
    points[:, :, :3] = np.where(valid[:, :, None], data.positions * 1e3, 0.0)
    points[:, :, 3] = residual
    parts = [points.reshape(count, -1)]
    if data.analog is not None:
        parts.append(data.analog.samples.reshape(count, -1))
    return np.concatenate(parts, axis=1).astype("<f4")


def _rotation_words(rotations: Rotations) -> npt.NDArray[np.float32]:
    """Per frame and rotation the 4 x 4 matrix column after column (rotation, translation in mm,
    last row 0 0 0 1) and the residual; a missing sample is NaNs and -1, as Vicon writes it."""
    valid = rotations.valid
    count, labels = valid.shape
    quaternions = np.where(valid[:, :, None], rotations.quaternions, np.array([0.0, 0.0, 0.0, 1.0]))
    matrices = Rotation.from_quat(quaternions.reshape(-1, 4)).as_matrix().reshape(count, labels, 3, 3)
    words = np.zeros((count, labels, _ROTATION_WORDS), dtype="<f4")
    for column in range(3):
        words[:, :, 4 * column : 4 * column + 3] = matrices[:, :, :, column]
    words[:, :, 12:15] = rotations.positions * 1e3
    words[:, :, 15] = 1.0
    words[~valid, :16] = np.nan
    words[:, :, 16] = np.where(valid, 0.0, -1.0)
    return words


def _header(data: MarkerData, frames: int, step_mm: float, parameter_blocks: int) -> bytes:
    header = bytearray(512)
    analog_words = 0 if data.analog is None else data.analog.channel_count * data.analog.per_frame
    per_frame = 0 if data.analog is None else data.analog.per_frame
    first = min(data.first_frame, 0xFFFF) if frames else max(min(data.first_frame, 0xFFFF), 1)
    last = min(first + frames - 1, 0xFFFF)  # no frames: the last is before the first, as ezc3d writes it
    struct.pack_into("<BB", header, 0, 2, 0x50)
    struct.pack_into("<5H", header, 2, data.marker_count, analog_words, first, last, 10)
    struct.pack_into("<fHHf", header, 12, -step_mm, 2 + parameter_blocks, per_frame, data.rate_hz)
    struct.pack_into("<H", header, 298, 12345)
    events = data.header_events[:18]
    struct.pack_into("<H", header, 300, len(events))
    for k, event in enumerate(events):
        struct.pack_into("<f", header, 304 + 4 * k, event.time_s)
        header[376 + k] = int(event.displayed)
        header[396 + 4 * k : 400 + 4 * k] = event.label.encode("latin-1", "replace")[:4].ljust(4, b" ")
    return bytes(header)


def rows_of(data: MarkerData, rows: slice) -> MarkerData:
    """Frames ``rows`` of ``data`` (a step slice), with their analog samples and rotations."""
    analog, rotations = data.analog, data.rotations
    if analog is not None:
        per = analog.per_frame
        samples = analog.samples[rows.start * per : rows.stop * per]
        analog = Analog(samples, per, analog.labels, analog.rate_hz)
    if rotations is not None:
        rotations = rows_of_rotations(rotations, rows)
    return data.replace(
        positions=data.positions[rows],
        valid=data.valid[rows],
        residual=data.residual[rows],
        filled=data.filled[rows],
        analog=analog,
        rotations=rotations,
    )


def write_c3d(
    path: str | os.PathLike[str],
    data: MarkerData,
    force: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> None:
    """Write ``data`` to ``path`` atomically; FormatError if ``path`` exists and not ``force``.

    Every group of ``data.parameters`` is written with its values, but for ``OWNED``; analog
    samples and rotations follow the points. See the module docstring for filled samples.
    ``progress`` is told ``(frames written, frames)`` chunk by chunk."""

    def chunks() -> Iterator[MarkerData]:
        for begin in range(0, data.frame_count, _CHUNK_FRAMES):
            end = min(begin + _CHUNK_FRAMES, data.frame_count)
            yield rows_of(data, slice(begin, end))
            if progress is not None:
                progress(end, data.frame_count)

    write_c3d_chunks(path, data, data.frame_count, largest_residual_mm(data), chunks, force=force)


def write_c3d_chunks(
    path: str | os.PathLike[str],
    head: MarkerData,
    frames: int,
    largest_residual: float,
    chunks: Callable[[], Iterable[MarkerData]],
    *,
    force: bool = False,
) -> None:
    """Write a C3D file chunk by chunk: ``head`` says what every chunk holds (labels, rate,
    parameters, events, analog layout, rotation labels), ``chunks()`` gives ``frames`` frames in
    order (called twice when there is a ROTATION group), ``largest_residual`` (mm) sets the
    residual step. Orientations go to a ROTATION group when its data start where every reader
    finds them, else to axis points (``capd.formats.c3d_axes``)."""
    step_mm = _residual_step_mm(head, largest_residual)
    if head.rotations is not None and not head.rotations.labels:
        head = head.replace(rotations=None)
    section, rotation_block = _parameter_section(path, head, frames, step_mm)
    produce = chunks
    if rotation_block > c3d_axes.LAST_ROTATION_BLOCK:
        oriented = head.rotations.labels if head.rotations is not None else []
        taken = set(head.labels) & set(c3d_axes.axis_labels(oriented))
        if taken:
            raise FormatError(str(path), f"cannot write orientations as axis points: {min(taken)!r} is a point already")
        head = _with_axis_points(head)

        def produce() -> Iterator[MarkerData]:
            return (_with_axis_points(chunk) for chunk in chunks())

        section, rotation_block = _parameter_section(path, head, frames, step_mm, oriented)

    def write(handle: BinaryIO) -> None:
        handle.write(_header(head, frames, step_mm, len(section) // 512))
        handle.write(section)
        written = 0
        for chunk in produce():
            handle.write(_frame_words(chunk, step_mm).tobytes())
            written += chunk.frame_count
        if written != frames:
            raise FormatError(str(path), f"{written} frames were given where {frames} were announced")
        _pad(handle)
        if rotation_block:
            for chunk in produce():
                assert chunk.rotations is not None
                handle.write(_rotation_words(chunk.rotations).tobytes())
            _pad(handle)

    write_atomically(path, write, force)


def _parameter_section(
    path: str | os.PathLike[str], head: MarkerData, frames: int, step_mm: float, oriented: list[str] | None = None
) -> tuple[bytes, int]:
    """The parameter section of a file of ``head``'s layout, and the first block of its
    ROTATION data (0 without rotations); ``oriented``: channels written as axis points."""
    parameters = _output_parameters(head, frames, step_mm, oriented or [])
    analog_words = 0 if head.analog is None else head.analog.channel_count * head.analog.per_frame
    frame_bytes = 4 * (4 * head.marker_count + analog_words)
    rotation_block = 0
    if head.rotations is not None:
        _rotation_group(parameters, head.rotations, head.rate_hz, 0)
    point = parameters.group("POINT")
    assert point is not None
    # Both data starts hold their place before the section is measured: setting them after must
    # not grow it past a block boundary (values only change below).
    point.set(Parameter("DATA_START", INT16, (), bytes(2), "first data block"))
    blocks = len(parameters.encode()) // 512
    if head.rotations is not None:
        rotation_block = 2 + blocks + -(-frames * frame_bytes // 512)
        _rotation_group(parameters, head.rotations, head.rate_hz, min(rotation_block, 0xFFFF))
    point.set(Parameter("DATA_START", INT16, (), np.asarray([2 + blocks], dtype="<u2").tobytes(), "first data block"))
    section = parameters.encode()
    if len(section) // 512 != blocks:
        raise FormatError(str(path), "the parameter section changed size while it was written")
    return section, rotation_block


def _with_axis_points(data: MarkerData) -> MarkerData:
    """``data`` with its rotations as points and no rotations: a rotation without a point of its
    label gets one (its origin), then every rotation three axis points (``c3d_axes``)."""
    rotations = data.rotations
    if rotations is None:
        return data
    missing = [k for k, label in enumerate(rotations.labels) if label not in data.labels]
    axes = c3d_axes.axis_positions(rotations.positions, rotations.quaternions, rotations.valid)
    added_valid = np.concatenate([rotations.valid[:, missing], np.repeat(rotations.valid, 3, axis=1)], axis=1)
    zeros = np.zeros(added_valid.shape)
    return data.replace(
        labels=[*data.labels, *(rotations.labels[k] for k in missing), *c3d_axes.axis_labels(rotations.labels)],
        positions=np.concatenate([data.positions, rotations.positions[:, missing], axes], axis=1),
        valid=np.concatenate([data.valid, added_valid], axis=1),
        residual=np.concatenate([data.residual, zeros], axis=1),
        filled=np.concatenate([data.filled, zeros.astype(bool)], axis=1),
        rotations=None,
    )


def _pad(handle: BinaryIO) -> None:
    remainder = handle.tell() % 512
    if remainder:
        handle.write(b"\x00" * (512 - remainder))

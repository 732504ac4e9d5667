"""C3D marker files, read and written through the ``c3d`` package; points only, no analog, no processing.

Reading accepts every processor type the package reads (Intel, DEC, MIPS), integer or float
storage, and converts ``POINT:UNITS`` (mm, cm, m, in) to metres at this boundary. A sample is
missing when its residual word is negative or its three coordinates are all zero.

Writing stores float points in millimetres, Intel order, atomically (a temporary file beside the
target, then ``os.replace``), and refuses an existing target unless forced. Takes longer than
65,535 frames get ``POINT:LONG_FRAMES`` and ``TRIAL:ACTUAL_END_FIELD`` from the package.

How filled samples survive a round trip: C3D's own convention is that a residual of exactly 0
(with no camera bits) marks a modelled, interpolated sample. capd writes every filled sample that
way, writes every measured sample with a residual of at least one residual step (so a measured
zero residual becomes the smallest non-zero one, ``POINT:SCALE`` millimetres), and records the
convention in the parameter ``CAPD:FILLED_MARK = "ZERO_RESIDUAL"``. On reading, samples count as
filled only in files that carry that parameter: many real files (the CMU takes, for one) store a
zero residual on every measured sample, so the convention alone would call them all filled.
"""

from __future__ import annotations

import dataclasses
import io
import os
import struct
import warnings
from dataclasses import dataclass
from typing import Any, BinaryIO

import c3d
import numpy as np

from capd.errors import FormatError
from capd.files import write_atomically
from capd.frame import BoolArray, FloatArray

METRES_PER_UNIT = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "in": 0.0254}

FILLED_MARK_GROUP = "CAPD"
FILLED_MARK_PARAMETER = "FILLED_MARK"
FILLED_MARK_VALUE = "ZERO_RESIDUAL"

_SMALLEST_RESIDUAL_STEP_MM = 0.01
_RESIDUAL_STEPS = 255  # the residual is one byte of the residual/camera word


@dataclass(frozen=True)
class MarkerData:
    """The markers of one C3D file (or of one take), in capd's conventions.

    ``positions`` (T, N, 3) metres, ``valid`` (T, N), ``residual`` (T, N) metres (0 where
    missing), ``filled`` (T, N) for samples a gap fill produced. ``first_frame`` is the file's
    first frame number; ``units_source`` says where the length unit came from and
    ``metres_per_unit`` is the factor applied (points that are not lengths, such as Plug-in
    Gait's angle outputs, are recovered as ``positions / metres_per_unit``).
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

    def __post_init__(self) -> None:
        frames, markers = self.valid.shape
        if self.positions.shape != (frames, markers, 3):
            raise ValueError(f"positions {self.positions.shape} do not match valid {self.valid.shape}")
        if self.residual.shape != (frames, markers) or self.filled.shape != (frames, markers):
            raise ValueError("residual and filled must have the shape of valid")
        if len(self.labels) != markers:
            raise ValueError(f"{len(self.labels)} labels for {markers} markers")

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


def _units(reader: Any) -> tuple[float, str]:
    param = reader.get("POINT:UNITS")
    if param is None:
        return METRES_PER_UNIT["mm"], "default (no POINT:UNITS): mm"
    unit = param.string_value.strip().lower()
    if unit not in METRES_PER_UNIT:
        raise ValueError(f"POINT:UNITS {unit!r} is not a length unit capd knows (mm, cm, m, in)")
    return METRES_PER_UNIT[unit], f"POINT:UNITS {unit!r}"


def _labels(reader: Any, count: int) -> list[str]:
    labels: list[str] = []
    for name in ("POINT:LABELS", "POINT:LABELS2", "POINT:LABELS3"):
        param = reader.get(name)
        if param is None:
            break
        labels.extend(str(label).strip() for label in param.string_array)
    labels = labels[:count]
    labels.extend(f"point{i + 1}" for i in range(len(labels), count))
    return labels


def _is_filled_marked(reader: Any) -> bool:
    param = reader.get(f"{FILLED_MARK_GROUP}:{FILLED_MARK_PARAMETER}")
    return param is not None and param.string_value.strip() == FILLED_MARK_VALUE


def _read(handle: io.BufferedReader, size: int) -> MarkerData:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = c3d.Reader(handle)
    metres_per_unit, units_source = _units(reader)
    markers = int(reader.point_used)
    frames = int(reader.last_frame) - int(reader.first_frame) + 1
    if frames < 0:
        raise ValueError(f"last frame {reader.last_frame} is before first frame {reader.first_frame}")
    word_bytes = 4 if reader.point_scale < 0 else 2
    analog_bytes = int(reader.analog_used) * int(reader.analog_per_frame) * word_bytes
    frame_bytes = 4 * markers * word_bytes + analog_bytes
    data_start = (int(reader.header.data_block) - 1) * 512
    if data_start + frames * frame_bytes > size:
        available = max(0, size - data_start) // frame_bytes if frame_bytes else 0
        raise ValueError(f"truncated: the header promises {frames} frames, the file holds {available}")
    points = np.zeros((frames, markers, 5))
    read = 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _, frame_points, _ in reader.read_frames(copy=False):
            points[read] = frame_points
            read += 1
    if read != frames:
        raise ValueError(f"truncated: the header promises {frames} frames, the file holds {read}")
    coordinates = points[:, :, :3]
    residual_word = points[:, :, 3]
    valid = (residual_word >= 0) & np.any(coordinates != 0, axis=2) & np.all(np.isfinite(coordinates), axis=2)
    positions = np.where(valid[:, :, None], coordinates * metres_per_unit, 0.0)
    residual = np.where(valid, residual_word * metres_per_unit, 0.0)
    if _is_filled_marked(reader):
        filled = valid & (residual_word == 0) & (points[:, :, 4] == 0)
    else:
        filled = np.zeros_like(valid)
    return MarkerData(
        labels=_labels(reader, markers),
        rate_hz=float(reader.point_rate),
        positions=positions,
        valid=valid,
        residual=residual,
        filled=filled,
        first_frame=int(reader.first_frame),
        units_source=units_source,
        metres_per_unit=metres_per_unit,
    )


def read_c3d(path: str | os.PathLike[str]) -> MarkerData:
    """Read the points of a C3D file; FormatError naming the file for anything unreadable."""
    name = str(path)
    try:
        with open(path, "rb") as handle:
            size = os.fstat(handle.fileno()).st_size
            if size < 1024:
                raise FormatError(name, f"not a C3D file (only {size} bytes)")
            return _read(handle, size)
    except FormatError:
        raise
    except OSError as error:
        raise FormatError(name, f"cannot read: {error.strerror or error}") from error
    except (
        ValueError,
        struct.error,
        AssertionError,
        KeyError,
        IndexError,
        TypeError,
        UnicodeDecodeError,
        OverflowError,
        MemoryError,
        ZeroDivisionError,
        AttributeError,
        NameError,  # the package's UnboundLocalError on an unknown processor type
    ) as error:
        raise FormatError(name, f"not a readable C3D file: {error}") from error


def _residual_step_mm(data: MarkerData) -> float:
    largest_mm = float(np.max(data.residual[data.valid], initial=0.0)) * 1e3
    return max(_SMALLEST_RESIDUAL_STEP_MM, largest_mm / _RESIDUAL_STEPS)


def _writer(data: MarkerData) -> Any:
    step_mm = _residual_step_mm(data)
    writer = c3d.Writer(point_rate=data.rate_hz, point_scale=-step_mm, point_units="mm  ")
    writer.set_point_labels(data.labels)
    writer.set_start_frame(max(1, data.first_frame))
    group = writer.add_group(writer.numeric_key_next, FILLED_MARK_GROUP, "capd conventions")
    group.add_str(
        FILLED_MARK_PARAMETER,
        "filled samples have residual 0, measured ones > 0",
        FILLED_MARK_VALUE,
        len(FILLED_MARK_VALUE),
    )
    measured_residual = np.clip(np.round(data.residual * 1e3 / step_mm), 1, _RESIDUAL_STEPS) * step_mm
    residual = np.where(data.filled, 0.0, measured_residual)
    residual = np.where(data.valid, residual, -1.0)
    coordinates = np.where(data.valid[:, :, None], data.positions * 1e3, 0.0)
    points = np.zeros((data.frame_count, data.marker_count, 5), dtype=np.float32)
    points[:, :, :3] = coordinates
    points[:, :, 3] = residual
    no_analog = np.zeros((0, 0), dtype=np.float32)
    writer.add_frames([(points[t], no_analog) for t in range(data.frame_count)])
    return writer


def write_c3d(path: str | os.PathLike[str], data: MarkerData, force: bool = False) -> None:
    """Write ``data`` to ``path`` atomically; FormatError if ``path`` exists and not ``force``.

    Points only (no analog channels). See the module docstring for how filled samples are marked.
    """
    if data.frame_count == 0:
        raise FormatError(str(path), "no frames to write")
    writer = _writer(data)

    def write(handle: BinaryIO) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            writer.write(handle)

    write_atomically(path, write, force)

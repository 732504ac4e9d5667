"""Conversion between takes and the file formats capd knows, chosen by file suffix; no format code.

Every conversion goes through a take in memory (``TakeData``): ``load`` reads a take, C3D, BVH
or ASF/AMC file into one, ``save`` writes one as a take, C3D, BVH or CSV. Units and axes change
only inside the format modules, at their boundaries. Conversion of a large file shows a progress
line on a terminal (stderr) and stays quiet when stderr is not one.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from capd.errors import FormatError, UsageError
from capd.formats import asf_amc, bvh, c3d, csv_export, xdf
from capd.frame import Channel, ChannelKind, RigLayout
from capd.takes.model import FrameBlock, TakeData, TakeHeader, regular_times_ns
from capd.takes.reader import TakeReader
from capd.takes.writer import PART_SUFFIX, write_take

READ_FORMATS = ("take", "c3d", "bvh", "amc", "xdf")
WRITE_FORMATS = ("take", "c3d", "bvh", "csv", "xdf")
_SUFFIXES = {".take": "take", ".c3d": "c3d", ".bvh": "bvh", ".amc": "amc", ".csv": "csv", ".asf": "asf", ".xdf": "xdf"}
_PROGRESS_MIN_FRAMES = 20_000


@dataclass(frozen=True)
class ConvertOptions:
    force: bool = False
    order: str | None = None  # BVH rotation order on write, e.g. "ZXY"
    bvh_units: str = "cm"  # what a BVH file's lengths are (BVH does not say)
    bvh_up: str = "y"
    asf: str | None = None  # the ASF skeleton of an AMC motion (found beside it when None)
    amc_rate_hz: float = asf_amc.DEFAULT_RATE_HZ
    stream: str | None = None  # the XDF stream to read (default: its MoCap streams)


def file_format(path: str | os.PathLike[str]) -> str:
    name = str(path).lower()
    if name.endswith(PART_SUFFIX):
        return "take"
    found = _SUFFIXES.get(Path(name).suffix)
    if found is None:
        known = ", ".join(sorted(_SUFFIXES))
        raise UsageError(f"{path}: unknown file type (known suffixes: {known}, {PART_SUFFIX})")
    return found


class Progress:
    """A progress line on stderr when it is a terminal; nothing otherwise."""

    def __init__(self, label: str, enabled: bool | None = None) -> None:
        self.label = label
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self._shown = -1

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or total < _PROGRESS_MIN_FRAMES:
            return
        percent = 100 * done // max(total, 1)
        if percent != self._shown:
            self._shown = percent
            filled = percent // 4
            sys.stderr.write(f"\r{self.label} [{'#' * filled}{'.' * (25 - filled)}] {percent:3d}%")
            sys.stderr.flush()

    def finish(self) -> None:
        if self.enabled and self._shown >= 0:
            sys.stderr.write("\n")
            sys.stderr.flush()


def markers_to_take(data: c3d.MarkerData, name: str) -> TakeData:
    """A take of a C3D file's points: one marker channel per label, times from frame 0."""
    channels = [Channel(label, ChannelKind.MARKER, "c3d", i) for i, label in enumerate(data.labels)]
    block = FrameBlock.of_size(data.frame_count, data.marker_count)
    block.seq = np.arange(data.frame_count, dtype=np.int64) + data.first_frame
    block.t_host_ns = regular_times_ns(0, data.frame_count, data.rate_hz)
    block.positions = data.positions
    block.valid = data.valid
    block.filled = data.filled
    block.residual = data.residual
    source = {
        "format": "c3d",
        "file": name,
        "first_frame": data.first_frame,
        "units": data.units_source,
        "metres_per_unit": data.metres_per_unit,
    }
    header = TakeHeader(RigLayout("c3d", channels), data.rate_hz, 0, 0, source=source)
    return TakeData(header, block)


def _rate_hz(data: TakeData) -> float:
    if data.header.rate_hz:
        return data.header.rate_hz
    times = data.frames.t_host_ns
    if len(times) < 2:
        raise FormatError(data.header.source.get("file", "take"), "has no rate and too few frames to measure one")
    return float(1e9 / np.median(np.diff(times)))


def take_to_markers(data: TakeData) -> c3d.MarkerData:
    """Every channel's positions as C3D points (markers, sensors and joints alike)."""
    frames = data.frames
    first_frame = int(data.header.source.get("first_frame", 1)) if data.header.source.get("format") == "c3d" else 1
    return c3d.MarkerData(
        labels=data.header.layout.names,
        rate_hz=_rate_hz(data),
        positions=frames.positions,
        valid=frames.valid,
        residual=frames.residual,
        filled=frames.filled,
        first_frame=first_frame,
    )


def _load_take(path: str, progress: Progress) -> TakeData:
    with TakeReader(path) as reader:
        blocks: list[FrameBlock] = []
        raw = []
        total = reader.frame_count
        done = 0
        for item in reader.records():
            if isinstance(item, FrameBlock):
                blocks.append(item)
                done += len(item)
                progress(done, total)
            else:
                raw.append(item)
        try:
            frames = FrameBlock.concatenate(blocks, len(reader.header.layout))
        except ValueError as error:
            raise FormatError(path, f"frames do not fit together: {error}") from error
        return TakeData(reader.header, frames, raw)


def load(
    path: str | os.PathLike[str], options: ConvertOptions | None = None, progress: Progress | None = None
) -> TakeData:
    """Read any file capd reads into a take."""
    options = options or ConvertOptions()
    progress = progress or Progress(f"reading {path}", enabled=False)
    name = str(path)
    kind = file_format(path)
    if kind == "take":
        return _load_take(name, progress)
    if kind == "c3d":
        return markers_to_take(c3d.read_c3d(path), Path(path).name)
    if kind == "bvh":
        return bvh.bvh_to_take(bvh.read_bvh(path), Path(path).name, options.bvh_units, options.bvh_up)
    if kind == "amc":
        return asf_amc.read_asf_amc(path, options.asf, options.amc_rate_hz)
    if kind == "xdf":
        return xdf.read_xdf(path, options.stream)
    if kind == "asf":
        raise UsageError(f"{path}: an ASF file is a skeleton only; convert its AMC motion (with --asf {path})")
    raise UsageError(f"{path}: capd does not read {kind} files (it reads {', '.join(READ_FORMATS)})")


def check_order(order: str | None) -> None:
    if order is not None and sorted(order.upper()) != ["X", "Y", "Z"]:
        raise UsageError(f"--order {order!r}: expected the letters X, Y and Z in some order, e.g. ZXY")


def save(
    data: TakeData,
    path: str | os.PathLike[str],
    options: ConvertOptions | None = None,
    progress: Progress | None = None,
) -> None:
    """Write a take as any file capd writes; an existing file is refused unless ``force``."""
    options = options or ConvertOptions()
    kind = file_format(path)
    name = str(path)
    if kind not in WRITE_FORMATS:
        raise UsageError(f"{path}: capd does not write {kind} files (it writes {', '.join(WRITE_FORMATS)})")
    if Path(path).exists() and not options.force:
        raise FormatError(name, "exists already (use --force to overwrite)")
    if kind == "take":
        write_take(path, data, options.force, progress)
    elif kind == "c3d":
        c3d.write_c3d(path, take_to_markers(data), options.force)
    elif kind == "bvh":
        check_order(options.order)
        order = None if options.order is None else options.order.upper()
        bvh.write_bvh(path, bvh.take_to_bvh(data, name, order), options.force, progress)
    elif kind == "xdf":
        xdf.write_xdf(path, data, options.force)
    else:
        csv_export.write_csv(path, data, options.force, progress)


def convert(
    source: str, target: str, options: ConvertOptions, on_terminal: Callable[[], bool] = sys.stderr.isatty
) -> TakeData:
    """Read ``source`` and write it as ``target``; return what was converted."""
    if Path(source).resolve() == Path(target).resolve():
        raise UsageError(f"{target}: the output is the input")
    file_format(source)
    kind = file_format(target)
    check_order(options.order)
    if Path(target).exists() and not options.force:
        raise FormatError(target, "exists already (use --force to overwrite)")
    if kind not in WRITE_FORMATS:
        raise UsageError(f"{target}: capd does not write {kind} files (it writes {', '.join(WRITE_FORMATS)})")
    enabled = on_terminal()
    reading = Progress(f"reading {Path(source).name}", enabled)
    data = load(source, options, reading)
    reading.finish()
    writing = Progress(f"writing {Path(target).name}", enabled)
    try:
        save(data, target, options, writing)
    except OSError as error:
        raise FormatError(target, f"cannot write: {error.strerror or error}") from error
    finally:
        writing.finish()
    return data

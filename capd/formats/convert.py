"""Conversion between takes and the file formats capd knows, chosen by file suffix; no format code.

``load`` reads a take, C3D, BVH or ASF/AMC file into a take in memory (``TakeData``), ``save``
writes one as a take, C3D, BVH or CSV. ``convert`` streams what it can: take, C3D and BVH files
go to take, C3D, BVH or CSV chunk by chunk, so memory stays flat with the take's length; other
pairs (ASF/AMC and XDF in or out) go through memory. Units and axes change only inside the
format modules, at their boundaries. A conversion that runs for more than a second shows a
progress bar on a terminal (stderr, ``capd.progress``) and stays quiet when stderr is not one.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from capd.errors import FormatError, UsageError
from capd.formats import asf_amc, bvh, c3d, c3d_take, csv_export, xdf
from capd.progress import ProgressBar
from capd.takes.model import FrameBlock, ProgressCallback, RawRecord, TakeData, TakeHeader
from capd.takes.reader import TakeReader
from capd.takes.writer import PART_SUFFIX, published_take, write_take

READ_FORMATS = ("take", "c3d", "bvh", "amc", "xdf")
WRITE_FORMATS = ("take", "c3d", "bvh", "csv", "xdf")
_SUFFIXES = {".take": "take", ".c3d": "c3d", ".bvh": "bvh", ".amc": "amc", ".csv": "csv", ".asf": "asf", ".xdf": "xdf"}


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


def _rate_hz(data: TakeData) -> float:
    if data.header.rate_hz:
        return data.header.rate_hz
    times = data.frames.t_host_ns
    if len(times) < 2:
        raise FormatError(data.header.source.get("file", "take"), "has no rate and too few frames to measure one")
    return float(1e9 / np.median(np.diff(times)))


def _load_take(path: str, progress: ProgressCallback | None) -> TakeData:
    with TakeReader(path) as reader:
        blocks: list[FrameBlock] = []
        raw = []
        total = reader.frame_count
        done = 0
        for item in reader.records():
            if isinstance(item, FrameBlock):
                blocks.append(item)
                done += len(item)
                if progress is not None:
                    progress(done, total)
            else:
                raw.append(item)
        try:
            frames = FrameBlock.concatenate(blocks, len(reader.header.layout))
        except ValueError as error:
            raise FormatError(path, f"frames do not fit together: {error}") from error
        return TakeData(reader.header, frames, raw)


def load(
    path: str | os.PathLike[str],
    options: ConvertOptions | None = None,
    progress: ProgressCallback | None = None,
    warnings: list[str] | None = None,
) -> TakeData:
    """Read any file capd reads into a take; what was read past goes to ``warnings``."""
    options = options or ConvertOptions()
    name = str(path)
    kind = file_format(path)
    if kind == "take":
        return _load_take(name, progress)
    if kind == "c3d":
        markers = c3d.read_c3d(path)
        if warnings is not None:
            warnings.extend(markers.warnings)
        return c3d_take.markers_to_take(markers, Path(path).name)
    if kind == "bvh":
        with bvh.BvhStream.open(path) as motion:
            if warnings is not None:
                warnings.extend(motion.warnings)
            return bvh.bvh_to_take(motion.read(), Path(path).name, options.bvh_units, options.bvh_up)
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
    progress: ProgressCallback | None = None,
    warnings: list[str] | None = None,
) -> None:
    """Write a take as any file capd writes; an existing file is refused unless ``force``.

    What could not be written (analog that no longer fits a trimmed take) goes to ``warnings``."""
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
        c3d.write_c3d(
            path, c3d_take.take_to_markers(data, _rate_hz(data), [] if warnings is None else warnings), options.force
        )
    elif kind == "bvh":
        check_order(options.order)
        order = None if options.order is None else options.order.upper()
        bvh.write_bvh(path, bvh.take_to_bvh(data, name, order), options.force, progress)
    elif kind == "xdf":
        xdf.write_xdf(path, data, options.force)
    else:
        csv_export.write_csv(path, data, options.force, progress)


_STREAMED_FROM = ("take", "c3d", "bvh")
_STREAMED_TO = ("take", "c3d", "bvh", "csv")


class _Source:
    """A take, C3D or BVH file read chunk by chunk: its header, frame count and records in order
    (raw records before the frames they came with); ``records()`` may be called more than once."""

    def __init__(self, path: str, kind: str, options: ConvertOptions, warnings: list[str]) -> None:
        self.path, self.kind, self.options = path, kind, options
        self.name = Path(path).name
        if kind == "c3d":
            with c3d.C3DStream(path) as stream:
                warnings.extend(stream.head.warnings)
                self.frame_count = stream.frame_count
                self.header = c3d_take.markers_to_take(stream.head, self.name).header
        elif kind == "bvh":
            with bvh.BvhStream.open(path) as motion:
                warnings.extend(motion.warnings)
                self.frame_count = motion.frame_count
                self.header = self._bvh_take(motion, np.zeros((0, motion.channel_count)), 0).header
        else:
            with TakeReader(path) as reader:
                self.frame_count = reader.frame_count
                self.header = reader.header

    def _bvh_take(self, motion: bvh.BvhStream, values: np.ndarray, first_frame: int) -> TakeData:
        piece = bvh.BvhFile(motion.joints, motion.frame_time_s, values)
        return bvh.bvh_to_take(piece, self.name, self.options.bvh_units, self.options.bvh_up, first_frame)

    def records(self) -> Iterator[FrameBlock | RawRecord]:
        if self.kind == "take":
            with TakeReader(self.path) as reader:
                yield from reader.records()
            return
        offset = 0
        if self.kind == "bvh":
            with bvh.BvhStream.open(self.path) as motion:
                for values in motion.chunks():
                    yield self._bvh_take(motion, values, offset).frames
                    offset += len(values)
            return
        with c3d.C3DStream(self.path) as stream:
            for chunk in stream.chunks():
                piece = c3d_take.markers_to_take(chunk, self.name, offset)
                yield from piece.raw
                yield piece.frames
                offset += chunk.frame_count

    def blocks(self, progress: ProgressCallback | None = None) -> Iterator[FrameBlock]:
        done = 0
        for item in self.records():
            if isinstance(item, FrameBlock):
                yield item
                done += len(item)
                if progress is not None:
                    progress(done, self.frame_count)


def _stream_to_take(source: _Source, target: str, force: bool, progress: ProgressCallback) -> None:
    """The take file written chunk by chunk, published as ``write_take`` does."""
    with published_take(Path(target), source.header, force) as take:
        done = 0
        for item in source.records():
            if isinstance(item, FrameBlock):
                take.write_block(item)
                done += len(item)
                progress(done, source.frame_count)
            else:
                take.write_raw(item)


def _stream_to_bvh(source: _Source, target: str, options: ConvertOptions, progress: ProgressCallback) -> None:
    """The BVH file written chunk by chunk; a take none of whose frames has joints is refused,
    as when it is converted whole."""
    order = None if options.order is None else options.order.upper()
    export = bvh.BvhExport.of(source.header, target, order)
    frame_time = bvh.header_frame_time(source.header)
    assert frame_time is not None  # convert() streams only takes that state it
    with_joints = False

    def chunks() -> Iterator[np.ndarray]:
        nonlocal with_joints
        for block in source.blocks():
            with_joints |= block.joints is not None
            yield export.values(block)
        if source.frame_count and not with_joints:
            raise FormatError(target, "the take has no skeleton (BVH needs one: convert from BVH or ASF/AMC)")

    bvh.write_bvh_chunks(
        target, export.joints, frame_time, source.frame_count, chunks(), force=options.force, progress=progress
    )


def _stream_to_c3d(source: _Source, target: str, force: bool, progress: ProgressCallback, warnings: list[str]) -> None:
    """Two passes over the source: the largest residual and the analog values, then the file (a
    BVH has neither, so its motion is read once, or twice when orientations follow the points)."""
    largest, analog_values, frames = 0.0, 0, source.frame_count if source.kind == "bvh" else 0
    for item in () if source.kind == "bvh" else source.records():
        if isinstance(item, FrameBlock):
            largest = max(largest, float(np.max(item.residual[item.valid], initial=0.0)) * 1e3)
            frames += len(item)
        elif item.device == c3d_take.ANALOG_DEVICE:
            analog_values += len(item.data) // 4
    empty = TakeData(source.header, FrameBlock.empty(len(source.header.layout)))
    head = c3d_take.take_to_markers(empty, _rate_hz_of(source.header), warnings)
    if head.analog is not None and analog_values != frames * head.analog.per_frame * head.analog.channel_count:
        warnings.append(
            f"the take holds {analog_values} analog values where its {frames} frames need "
            f"{frames * head.analog.per_frame * head.analog.channel_count}: the analog channels were not written"
        )
        head = head.replace(analog=None)

    def chunks() -> Iterator[c3d.MarkerData]:
        pending = np.zeros(0, dtype="<f4")
        done = 0
        for item in source.records():
            if isinstance(item, RawRecord):
                if item.device == c3d_take.ANALOG_DEVICE and head.analog is not None:
                    pending = np.concatenate([pending, np.frombuffer(item.data, dtype="<f4")])
                continue
            raw = []
            if head.analog is not None:
                needed = len(item) * head.analog.per_frame * head.analog.channel_count
                raw = [RawRecord(c3d_take.ANALOG_DEVICE, 0, pending[:needed].tobytes())]
                pending = pending[needed:]
            yield c3d_take.take_to_markers(TakeData(source.header, item, raw), head.rate_hz, warnings)
            done += len(item)
            progress(done, frames)

    c3d.write_c3d_chunks(target, head, frames, largest, chunks, force=force)


def _rate_hz_of(header: TakeHeader) -> float:
    if not header.rate_hz:
        raise FormatError(header.source.get("file", "take"), "has no rate: convert it through memory")
    return header.rate_hz


def _streams(source: _Source, kind: str) -> bool:
    """Whether ``source`` can go to ``kind`` chunk by chunk: a C3D needs the take's rate and a
    BVH its frame time up front (a take without them is measured in memory)."""
    if source.kind not in _STREAMED_FROM or kind not in _STREAMED_TO:
        return False
    if kind == "c3d":
        return bool(source.header.rate_hz)
    if kind == "bvh":
        return bvh.header_frame_time(source.header) is not None
    return True


def _stream(
    source: _Source, target: str, kind: str, options: ConvertOptions, *, progress: ProgressCallback, warnings: list[str]
) -> None:
    if kind == "take":
        _stream_to_take(source, target, options.force, progress)
    elif kind == "csv":
        blocks = source.blocks()
        total = source.frame_count
        layout = source.header.layout
        csv_export.write_csv_blocks(target, layout, blocks, force=options.force, progress=progress, total=total)
    elif kind == "bvh":
        _stream_to_bvh(source, target, options, progress)
    else:
        _stream_to_c3d(source, target, options.force, progress, warnings)


def convert(
    source: str,
    target: str,
    options: ConvertOptions,
    on_terminal: Callable[[], bool] | None = None,
    warnings: list[str] | None = None,
) -> tuple[TakeHeader, int]:
    """Read ``source`` and write it as ``target``; return the header and frame count converted.

    Take, C3D and BVH files go to take, C3D, BVH and CSV chunk by chunk (memory does not grow
    with the take's length); other pairs go through a take in memory.

    Inconsistencies read past and data that could not be written are told in ``warnings``."""
    if Path(source).resolve() == Path(target).resolve():
        raise UsageError(f"{target}: the output is the input")
    file_format(source)
    kind = file_format(target)
    check_order(options.order)
    if Path(target).exists() and not options.force:
        raise FormatError(target, "exists already (use --force to overwrite)")
    if kind not in WRITE_FORMATS:
        raise UsageError(f"{target}: capd does not write {kind} files (it writes {', '.join(WRITE_FORMATS)})")
    enabled = on_terminal() if on_terminal is not None else sys.stderr.isatty()  # the stream of the moment
    told: list[str] = [] if warnings is None else warnings
    source_kind = file_format(source)
    if source_kind in _STREAMED_FROM and kind in _STREAMED_TO:
        streamed = _Source(source, source_kind, options, told)
        if _streams(streamed, kind):
            converting = ProgressBar(f"converting {Path(source).name}", enabled=enabled)
            try:
                _stream(streamed, target, kind, options, progress=converting, warnings=told)
            except OSError as error:
                raise FormatError(target, f"cannot write: {error.strerror or error}") from error
            finally:
                converting.finish()
            return streamed.header, streamed.frame_count
    reading = ProgressBar(f"reading {Path(source).name}", enabled=enabled)
    try:
        data = load(source, options, reading, warnings)
    finally:
        reading.finish()  # an error's line then starts a line of its own
    writing = ProgressBar(f"writing {Path(target).name}", enabled=enabled)
    try:
        save(data, target, options, writing, warnings)
    except OSError as error:
        raise FormatError(target, f"cannot write: {error.strerror or error}") from error
    finally:
        writing.finish()
    return data.header, data.frame_count

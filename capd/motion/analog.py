"""A C3D's analog channels (force plates, EMG) carried through the motion operations with the frames; no file I/O.

Analog channels run at a whole number of samples per point frame (``capd.formats.c3d.Analog``):
the samples of frame ``k`` are rows ``k * per_frame`` to ``(k + 1) * per_frame``. Operations
that pick frames pick their samples (``frame_rows``), so a cut's analog is the source's, sample
for sample; joins put the operands' samples end to end (``joined``), and need the same channels
at the same rate and calibration (``check_joinable``); operations that re-time the frames
re-time the samples through the same time map (``retimed``), each channel interpolated
linearly. A resample keeps the analog rate when it is a whole multiple of the new point rate
(force plates stay at 1000 Hz when markers go from 100 Hz to 50 Hz, and the kept samples are
the recorded ones), else keeps the samples per frame (the analog rate scales with the point rate).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from capd.errors import FormatError
from capd.formats.c3d import Analog
from capd.frame import FloatArray

TimeMap = Callable[[FloatArray], FloatArray]
"""Output seconds to source seconds."""

_WHOLE = 1e-6  # a ratio of rates this close to an integer is that integer
_ON_SAMPLE = 1e-6  # a source position this close (in samples) to a sample is that sample


def frame_rows(analog: Analog, frames: slice | np.ndarray[Any, Any], frame_count: int) -> Analog:
    """The samples of point frames ``frames`` (of ``frame_count``), unchanged."""
    blocks = analog.samples.reshape(frame_count, analog.per_frame, analog.channel_count)[frames]
    return dataclasses.replace(analog, samples=blocks.reshape(-1, analog.channel_count))


def joined(parts: Sequence[Analog]) -> Analog:
    """``parts``' samples end to end (their layouts checked alike by ``check_joinable``)."""
    return dataclasses.replace(parts[0], samples=np.concatenate([p.samples for p in parts]))


def chosen(first: Analog, second: Analog, second_frames: np.ndarray[Any, Any]) -> Analog:
    """Per frame, ``second``'s samples where ``second_frames`` (bool, per frame) says, else ``first``'s."""
    pick = np.repeat(np.asarray(second_frames, dtype=bool), first.per_frame)[:, None]
    return dataclasses.replace(first, samples=np.where(pick, second.samples, first.samples))


def check_joinable(
    first: Analog | None,
    first_name: str,
    other: Analog | None,
    other_name: str,
    calibrations: tuple[FloatArray | None, FloatArray | None] = (None, None),
) -> None:
    """FormatError naming ``other`` and the channels when its analog cannot follow ``first``'s:
    other channels, order or rate, or (``calibrations``: each (2, C) offsets and gains, None
    when unknown) another calibration, under which its samples would read as other forces."""
    if first is None and other is None:
        return
    if first is None or other is None:
        holder, name = (first, first_name) if first is not None else (other, other_name)
        assert holder is not None
        lacking = other_name if first is not None else first_name
        raise FormatError(
            lacking,
            f"has no analog channels, {name} has {holder.channel_count} ({_listed(holder.labels)}): "
            "joined, the analog would not cover the whole motion",
        )
    problems = []
    only_first = [label for label in first.labels if label not in other.labels]
    only_other = [label for label in other.labels if label not in first.labels]
    if only_first:
        problems.append(f"lacks {_listed(only_first)}")
    if only_other:
        problems.append(f"has {_listed(only_other)} that {first_name} lacks")
    if not problems and first.labels != other.labels:
        problems.append("has them in another order")
    if not problems and (first.per_frame != other.per_frame or not np.isclose(first.rate_hz, other.rate_hz)):
        problems.append(f"runs at {other.rate_hz:g} Hz, {first_name} at {first.rate_hz:g} Hz")
    mine, theirs = calibrations
    if not problems and mine is not None and theirs is not None:
        differ = ~np.all(np.isclose(mine, theirs, rtol=1e-6, atol=0.0), axis=0)
        if np.any(differ):
            problems.append(
                f"{_listed([label for label, d in zip(other.labels, differ, strict=True) if d])} "
                "have another offset or scale (ANALOG:OFFSET, SCALE, GEN_SCALE)"
            )
    if problems:
        raise FormatError(other_name, f"its analog channels differ from {first_name}'s: " + "; ".join(problems))


def _listed(labels: Sequence[str], shown: int = 6) -> str:
    more = f" and {len(labels) - shown} more" if len(labels) > shown else ""
    return ", ".join(labels[:shown]) + more


def retimed(analog: Analog, source_rate_hz: float, rate_hz: float, frame_count: int, source_time: TimeMap) -> Analog:
    """``analog`` (of frames at ``source_rate_hz``) sampled for ``frame_count`` frames at ``rate_hz``,
    output time ``t`` taking the source's value at ``source_time(t)`` (linear between samples,
    held beyond the ends)."""
    ratio = analog.rate_hz / rate_hz
    if abs(ratio - round(ratio)) < _WHOLE * ratio and round(ratio) >= 1:
        per_frame, analog_rate = round(ratio), analog.rate_hz
    else:
        per_frame, analog_rate = analog.per_frame, analog.per_frame * rate_hz
    times = np.arange(frame_count * per_frame) / (per_frame * rate_hz)
    count = analog.samples.shape[0]
    position = np.clip(source_time(times) * (analog.per_frame * source_rate_hz), 0.0, max(count - 1, 0))
    nearest = np.rint(position)
    position = np.where(np.abs(position - nearest) < _ON_SAMPLE, nearest, position)
    before = np.floor(position).astype(np.intp)
    after = np.minimum(before + 1, count - 1)
    share = (position - before)[:, None]
    source = analog.samples
    between = (1.0 - share) * source[before] + share * source[after]
    samples = np.where(share > 0.0, between, source[before]).astype(source.dtype)
    return Analog(samples, per_frame, list(analog.labels), float(analog_rate))

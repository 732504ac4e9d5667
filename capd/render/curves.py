"""Curves over time of a take's joint angles or marker coordinates, with its time markers; no I/O.

A name that is a joint (of a take with joints, or of the SDF the markers follow) plots its
three Euler angles in its SDF order (degrees); a channel name plots its x, y and z (metres).
Samples the fill made (``filled``) are drawn over the curve as orange dots, so a reader sees
which stretch was measured and which guessed; each time marker of the take is a labelled
vertical line. One axes per name, sharing the time axis.
"""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from capd.errors import UsageError
from capd.frame import BoolArray, FloatArray
from capd.skeleton import Skeleton
from capd.stages.angles import JointModel, source_for
from capd.takes.model import TakeData

FILLED_COLOUR = "#ff7f0e"
MARKER_LINE_COLOUR = "#555555"
CURVE_COLOURS = ("#1f77b4", "#2ca02c", "#9467bd")


def _joint_angles(
    data: TakeData, skeleton: Skeleton | None, source: str | None
) -> tuple[list[str], list[str], FloatArray, BoolArray]:
    """Joint names, their Euler orders, angles (T, J, 3) and filled flags (T, J), if any."""
    frames = data.frames
    if frames.joints is not None:
        block = frames.joints
        return list(block.names), list(block.euler_orders), block.euler_deg, np.zeros(block.valid.shape, dtype=bool)
    if skeleton is None:
        return [], [], np.zeros((len(frames), 0, 3)), np.zeros((len(frames), 0), dtype=bool)
    model = JointModel(skeleton, source_for(skeleton, source), data.header.layout.names)
    rotations = frames.rotations if data.header.has_rotations else None
    angles = model.angles(frames.positions, frames.valid, rotations)
    filled = (frames.filled.astype(np.int64) @ model.needs.T.astype(np.int64)) > 0
    return model.names, model.orders, angles.euler_deg, filled


def plot_curves(
    data: TakeData, names: list[str], skeleton: Skeleton | None = None, source: str | None = None
) -> Figure:
    """The figure (Agg canvas) of ``names``' curves; UsageError naming what can be plotted."""
    joints, orders, angles, joint_filled = _joint_angles(data, skeleton, source)
    channels = data.header.layout.names
    unknown = [n for n in names if n not in joints and n not in channels]
    if unknown:
        known = ", ".join([*joints[:12], *channels[:12]])
        raise UsageError(f"no joint or channel {', '.join(unknown)} in the input (some it has: {known})")
    rate = data.header.rate_hz or 1.0
    time = np.arange(len(data.frames)) / rate
    figure = Figure(figsize=(9.0, 2.4 * len(names) + 0.6), dpi=100, facecolor="white")
    FigureCanvasAgg(figure)
    axes_list = figure.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    for axes, name in zip(axes_list, names, strict=True):
        if name in joints:
            joint = joints.index(name)
            values, filled = angles[:, joint], joint_filled[:, joint]
            labels = [f"{name} {axis} (deg)" for axis in orders[joint]]
        else:
            channel = channels.index(name)
            values = np.where(data.frames.valid[:, channel, None], data.frames.positions[:, channel], np.nan)
            filled = data.frames.filled[:, channel] & data.frames.valid[:, channel]
            labels = [f"{name} {axis} (m)" for axis in "xyz"]
        _curves(axes, time, values, filled, labels)
        _time_markers(axes, data)
    axes_list[-1].set_xlabel("time (s)")
    figure.tight_layout()
    return figure


def _curves(axes: Axes, time: FloatArray, values: FloatArray, filled: BoolArray, labels: list[str]) -> None:
    for k, label in enumerate(labels):
        axes.plot(time, values[:, k], color=CURVE_COLOURS[k], linewidth=1.4, label=label)
        if filled.any():
            axes.plot(time[filled], values[filled, k], "o", color=FILLED_COLOUR, markersize=3, label=None)
    if filled.any():
        axes.plot([], [], "o", color=FILLED_COLOUR, markersize=3, label="filled")
    axes.legend(loc="upper right", fontsize=7)
    axes.grid(True, color="#e0e0e0")


def _time_markers(axes: Axes, data: TakeData) -> None:
    for marker in data.header.markers:
        axes.axvline(marker.time_s, color=MARKER_LINE_COLOUR, linestyle="--", linewidth=1.0)
        axes.annotate(
            marker.name,
            (marker.time_s, 1.0),
            xycoords=("data", "axes fraction"),
            rotation=90,
            fontsize=7,
            va="top",
            ha="right",
        )

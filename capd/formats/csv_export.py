"""CSV export of a take: one row per frame, a header naming every column and its unit; no reading.

Columns: ``frame [number]`` (the take's seq), ``time [s]`` (from the first frame), then per
channel ``NAME x [m]``, ``NAME y [m]``, ``NAME z [m]`` (capd's Z-up axes), for channels with an
orientation ``NAME qx [quaternion]``…``NAME qw [quaternion]`` (scalar last), ``NAME residual
[m]`` and ``NAME filled [0/1]``. A missing sample leaves its position, orientation and residual cells empty. Values are
written with six decimals (a micrometre).
"""

from __future__ import annotations

import os

import numpy as np

from capd.files import write_text_atomically
from capd.frame import ChannelKind
from capd.takes.model import ProgressCallback, TakeData

_ROWS_PER_STEP = 2048


def _quote(name: str) -> str:
    if any(c in name for c in ',"\n'):
        return '"' + name.replace('"', '""') + '"'
    return name


def header_row(data: TakeData) -> list[str]:
    columns = ["frame [number]", "time [s]"]
    for channel in data.header.layout.channels:
        name = channel.name
        columns += [f"{name} x [m]", f"{name} y [m]", f"{name} z [m]"]
        if channel.kind is not ChannelKind.MARKER:
            columns += [
                f"{name} qx [quaternion]",
                f"{name} qy [quaternion]",
                f"{name} qz [quaternion]",
                f"{name} qw [quaternion]",
            ]
        columns += [f"{name} residual [m]", f"{name} filled [0/1]"]
    return columns


def csv_text(data: TakeData, progress: ProgressCallback | None = None) -> str:
    frames = data.frames
    count = len(frames)
    kinds = [c.kind for c in data.header.layout.channels]
    times = data.times_s()
    lines = [",".join(_quote(c) for c in header_row(data))]
    for begin in range(0, count, _ROWS_PER_STEP):
        rows = slice(begin, min(begin + _ROWS_PER_STEP, count))
        parts: list[np.ndarray] = [
            np.char.mod("%d", frames.seq[rows])[:, None],
            np.char.mod("%.6f", times[rows])[:, None],
        ]
        for index, kind in enumerate(kinds):
            valid = frames.valid[rows, index][:, None]
            cells = [np.char.mod("%.6f", frames.positions[rows, index])]
            if kind is not ChannelKind.MARKER:
                cells.append(np.char.mod("%.6f", frames.rotations[rows, index]))
            cells.append(np.char.mod("%.6f", frames.residual[rows, index])[:, None])
            parts.append(np.where(valid, np.concatenate(cells, axis=1), ""))
            parts.append(np.char.mod("%d", frames.filled[rows, index].astype(int))[:, None])
        table = np.concatenate(parts, axis=1)
        lines.extend(",".join(row) for row in table.tolist())
        if progress is not None:
            progress(rows.stop, count)
    return "\n".join(lines) + "\n"


def write_csv(
    path: str | os.PathLike[str], data: TakeData, force: bool = False, progress: ProgressCallback | None = None
) -> None:
    """Write ``data`` as CSV atomically; refuse an existing file unless ``force``."""
    write_text_atomically(path, csv_text(data, progress), force)

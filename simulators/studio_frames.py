"""What an optical rig round the simulated studio sent over OSC, gathered and cut to one pass
through the take, as the optical tests and benchmarks score it; no sockets, no scoring itself.

The simulated performer loops through the take on the monotonic clock, and the rig finds its
labels when the take comes round to its first frame, the start pose. One pass from there is
what is scored: where the take loops, the performer jumps back across the room, which no
performer does (the rig loses everyone and starts again from the start pose). Each frame's
exposure number comes from its raw arrival and device times (``trackir.exposure_numbers``), so
the pass is told by the cameras' own grid, whatever frames were lost on the way.
"""

from __future__ import annotations

from typing import Any

from capd.simulators.trackir import exposure_numbers

Markers = dict[str, list[Any]]  # each marker's message arguments, by name
NumberedFrames = list[tuple[int, Markers]]  # (exposure number, markers) of each frame


class StudioFrames:
    """The frames of rig ``rig`` in the order their messages came: each frame message's arguments
    and the marker messages after it."""

    def __init__(self, rig: str = "studio") -> None:
        self.frames: list[tuple[list[Any], Markers]] = []
        self.mixed: set[int] = set()  # frames given a marker twice: the next frame's message was lost
        self._frame = f"/capd/{rig}/frame"
        self._marker = f"/capd/{rig}/marker/"

    def add(self, address: str, args: list[Any]) -> None:
        """One OSC message, in the order received."""
        if address == self._frame:
            self.frames.append((args, {}))
        elif address.startswith(self._marker) and self.frames:
            markers = self.frames[-1][1]
            name = address.rsplit("/", 1)[1]
            if name in markers:
                self.mixed.add(len(self.frames) - 1)
            markers[name] = args

    def first_labelled_pass(
        self, keys: list[str], loop_frames: int, labelled_at_least: int
    ) -> tuple[NumberedFrames, bool] | None:
        """The frames, with their exposure numbers, of the first pass through the take (of
        ``loop_frames`` exposures) that the rig labelled from (near) its start, and whether that
        pass is over (a frame of the next pass came); None before the rig found its labels (a
        frame with ``labelled_at_least`` of the markers ``keys`` valid). Frames missing a marker's
        message, or given one twice, are left out."""
        whole = [f for i, f in enumerate(self.frames) if len(f[1]) == len(keys) and i not in self.mixed]
        found = next((i for i, (_, m) in enumerate(whole) if sum(m[k][3] for k in keys) >= labelled_at_least), None)
        if found is None:
            return None
        headers = [header for header, _ in whole[found:]]
        numbers = exposure_numbers([h[1] for h in headers], [h[2] for h in headers])
        first = int(numbers[0])
        # Labels found on the start pose or a few frames after it; found later than mid-pass,
        # the next pass is the first the rig sees whole.
        scored = first // loop_frames + int(first % loop_frames > loop_frames // 2)
        picked = [(int(k), m) for k, (_, m) in zip(numbers, whole[found:], strict=True) if k // loop_frames == scored]
        return picked, int(numbers[-1]) >= (scored + 1) * loop_frames

"""Time markers: adding and removing them, matching them across motions, and the BVH sidecar's text; no file I/O.

A BVH (or AMC) file has no place for markers, so they live beside it in ``NAME.markers.toml``::

    [[marker]]
    name = "LeftFootStrike"
    time_s = 0.4

Markers of one name repeat (every left heel strike); ``matched_times`` pairs the k-th marker of
a name in one motion with the k-th of that name in another, for synchronising a blend.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from collections.abc import Sequence
from pathlib import PurePath

from capd.errors import FormatError
from capd.motion.clip import TIME_TOLERANCE_S, Motion
from capd.takes.model import TimeMarker

SIDECAR_SUFFIX = ".markers.toml"


def sidecar_name(motion_file: str) -> str:
    """``walk.bvh`` → ``walk.markers.toml`` beside it."""
    path = PurePath(motion_file)
    return str(path.with_name(path.stem + SIDECAR_SUFFIX))


def parse_sidecar(text: str, path: str) -> list[TimeMarker]:
    """The markers of a sidecar file's text; FormatError naming ``path`` and the problem."""
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise FormatError(path, f"not a readable markers file: {error}") from None
    unknown = sorted(set(document) - {"marker"})
    if unknown:
        raise FormatError(path, f"unknown key {unknown[0]!r} (a markers file holds [[marker]] tables)")
    items = document.get("marker", [])
    if not isinstance(items, list):
        raise FormatError(path, "'marker' must be an array of tables ([[marker]])")
    markers = []
    for number, item in enumerate(items, start=1):
        where = f"marker {number}"
        if not isinstance(item, dict) or set(item) != {"name", "time_s"}:
            raise FormatError(path, f"{where}: needs exactly the keys name and time_s")
        name, time_s = item["name"], item["time_s"]
        if not isinstance(name, str) or not name:
            raise FormatError(path, f"{where}: name must be a non-empty string")
        if isinstance(time_s, bool) or not isinstance(time_s, int | float) or not math.isfinite(time_s) or time_s < 0:
            raise FormatError(path, f"{where}: time_s must be a number of seconds, 0 or more")
        markers.append(TimeMarker(name, float(time_s)))
    return sorted(markers, key=lambda m: m.time_s)


def format_sidecar(markers: Sequence[TimeMarker]) -> str:
    """The sidecar text of ``markers`` (the inverse of ``parse_sidecar``)."""
    lines = ["# time markers of the motion file beside this one (capd motion mark)"]
    for marker in markers:
        name = marker.name.replace("\\", "\\\\").replace('"', '\\"')
        lines += ["", "[[marker]]", f'name = "{name}"', f"time_s = {marker.time_s!r}"]
    return "\n".join(lines) + "\n"


def add_markers(motion: Motion, added: Sequence[TimeMarker]) -> Motion:
    """``motion`` with ``added`` markers; FormatError for a time outside it."""
    for marker in added:
        if not marker.name:
            raise FormatError(motion.name, "a marker needs a name (--add NAME@SECONDS)")
        if marker.time_s < -TIME_TOLERANCE_S or marker.time_s > motion.duration_s + TIME_TOLERANCE_S:
            raise FormatError(
                motion.name,
                f"marker {marker.name} at {marker.time_s:g} s is outside the motion (0 to {motion.duration_s:g} s)",
            )
    markers = sorted([*motion.markers, *added], key=lambda m: m.time_s)
    return motion.replace(markers=tuple(markers))


def remove_markers(motion: Motion, name: str) -> Motion:
    """``motion`` without its markers named ``name``; FormatError when it has none."""
    kept = tuple(m for m in motion.markers if m.name != name)
    if len(kept) == len(motion.markers):
        raise FormatError(motion.name, f"has no marker named {name!r}")
    return motion.replace(markers=kept)


def matched_times(reference: Motion, other: Motion) -> list[tuple[float, float]]:
    """(reference time, other's time) of the markers both have, the k-th of each name with the
    k-th; FormatError when names' counts differ, none match, or the pairs cross in time."""
    shared = sorted({m.name for m in reference.markers} & {m.name for m in other.markers})
    if not shared:
        raise FormatError(other.name, f"--sync: no marker name in common with {reference.name}")
    pairs = []
    for name in shared:
        mine = [m.time_s for m in reference.markers if m.name == name]
        theirs = [m.time_s for m in other.markers if m.name == name]
        if len(mine) != len(theirs):
            raise FormatError(
                other.name,
                f"--sync: {len(theirs)} markers {name!r}, {reference.name} has {len(mine)}: they cannot be matched",
            )
        pairs += list(zip(mine, theirs, strict=True))
    pairs.sort()
    for (ref_a, other_a), (ref_b, other_b) in itertools.pairwise(pairs):
        if ref_b - ref_a <= TIME_TOLERANCE_S or other_b - other_a <= TIME_TOLERANCE_S:
            raise FormatError(
                other.name,
                f"--sync: its markers at {other_a:g} s and {other_b:g} s come in another order (or at one time) "
                f"than {reference.name}'s at {ref_a:g} s and {ref_b:g} s: they cannot be matched",
            )
    return pairs

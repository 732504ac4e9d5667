"""Checks the tracker families' ``[[device]]`` options share, as ``Problem`` lists; not the options.

Each family's options dataclass keeps its own keys and ``check``; where two families ask the same
of a key (a channel list, a hemisphere vector, timings) they ask it here, in the same words.
"""

from __future__ import annotations

from capd.errors import Problem


def channel_list_problems(key: str, channels: list[int], most: int) -> list[Problem]:
    """``channels`` (the value of ``key``, e.g. ``stations``) must name channels 1 to ``most``, each once."""
    problems = []
    if not channels or any(not 1 <= c <= most for c in channels):
        problems.append(Problem(key, f"{key} must be 1-{most}, got {channels}"))
    if len(set(channels)) != len(channels):
        problems.append(Problem(key, f"a {key.removesuffix('s')} is listed twice"))
    return problems


def hemisphere_problems(hemisphere: list[float]) -> list[Problem]:
    if len(hemisphere) != 3:
        return [Problem("hemisphere", "expected three numbers (a vector toward the hemisphere)")]
    return []


def timing_problems(poll_hz: float, watchdog_s: float, answer_timeout_s: float) -> list[Problem]:
    if poll_hz <= 0 or watchdog_s <= 0 or answer_timeout_s <= 0:
        return [Problem("poll_hz", "poll_hz, watchdog_s and answer_timeout_s must be positive")]
    return []

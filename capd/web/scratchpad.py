"""The scratchpad's operations on joint motions: clips cut from motions, concatenated with transitions; no I/O.

A ``Recipe`` is what the page builds: clips (a motion of the library, from frame ``start`` to
``end``, exclusive) joined in order, with a transition of ``frames`` frames between each pair.
A transition overlaps the end of one clip with the start of the next, so the result has the
clips' frames less the transitions': joint rotations are slerped and
the root's path blended with a smooth weight, the next clip's root moved on the floor so it
starts where the transition begins. Every clip needs the same skeleton and frame rate.

This is the monitor's adapter onto motion operations until the motion library
(``capd.motion``) is there to call; the recipe it saves (``recipe_toml``) is in the format of
``capd motion compose`` (a cut node per clip, a concat node per join).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from capd.frame import FloatArray
from capd.takes.model import TakeData, TimeMarker
from capd.takes.motion import JointMotion, motion_to_take

MAX_CLIPS = 64


class RecipeError(ValueError):
    """A recipe the page sent that cannot be composed; the message says why, for the page."""


@dataclass(frozen=True)
class Clip:
    motion: str
    start: int = 0
    end: int | None = None  # exclusive; None: to the motion's end


@dataclass(frozen=True)
class Recipe:
    clips: list[Clip]
    transitions: list[int]  # frames between clip i and i + 1

    @classmethod
    def from_json(cls, data: object) -> Recipe:
        """A recipe from the page's JSON; ``RecipeError`` naming what is wrong."""
        if not isinstance(data, dict) or set(data) - {"clips", "transitions"}:
            raise RecipeError("a recipe is an object with 'clips' and 'transitions'")
        clips_data, transitions = data.get("clips"), data.get("transitions", [])
        if not isinstance(clips_data, list) or not 1 <= len(clips_data) <= MAX_CLIPS:
            raise RecipeError(f"a recipe has between 1 and {MAX_CLIPS} clips")
        clips = []
        for i, clip in enumerate(clips_data):
            if (
                not isinstance(clip, dict)
                or set(clip) - {"motion", "start", "end"}
                or not isinstance(clip.get("motion"), str)
            ):
                raise RecipeError(f"clip {i + 1}: expected {{motion, start, end}}")
            start, end = clip.get("start", 0), clip.get("end")
            if not _frame_number(start) or not (end is None or _frame_number(end)):
                raise RecipeError(f"clip {i + 1}: start and end are frame numbers")
            clips.append(Clip(clip["motion"], start, end))
        if (
            not isinstance(transitions, list)
            or len(transitions) != len(clips) - 1
            or not all(_frame_number(t) for t in transitions)
        ):
            raise RecipeError("one transition (a number of frames, 0 for a cut) between each pair of clips")
        return cls(clips, list(transitions))

    def to_json(self) -> dict[str, Any]:
        return {
            "clips": [{"motion": c.motion, "start": c.start, "end": c.end} for c in self.clips],
            "transitions": self.transitions,
        }


def _frame_number(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 10**9


def slerp(q0: FloatArray, q1: FloatArray, weight: FloatArray) -> FloatArray:
    """Unit quaternions (..., 4) from ``q0`` towards ``q1`` by ``weight`` (..., 1), the short way."""
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.clip(np.abs(dot), 0.0, 1.0)
    theta = np.arccos(dot)
    sine = np.sin(theta)
    near = sine < 1e-9
    safe = np.where(near, 1.0, sine)
    a = np.where(near, 1.0 - weight, np.sin((1.0 - weight) * theta) / safe)
    b = np.where(near, weight, np.sin(weight * theta) / safe)
    result = a * q0 + b * q1
    normalised: FloatArray = result / np.linalg.norm(result, axis=-1, keepdims=True)
    return normalised


@dataclass
class _Piece:
    motion: JointMotion
    markers: list[TimeMarker]


def _piece(data: TakeData, clip: Clip) -> _Piece:
    header, frames = data.header, data.frames
    skeleton, joints = header.skeleton, frames.joints
    if skeleton is None or joints is None or not header.rate_hz:
        raise RecipeError(f"{clip.motion}: has no skeleton motion (a BVH or ASF/AMC motion, or a take of one)")
    count = len(frames)
    end = count if clip.end is None else min(clip.end, count)
    if clip.start >= end:
        raise RecipeError(f"{clip.motion}: frames {clip.start} to {end} hold no frame (it has {count})")
    rows = slice(clip.start, end)
    translations = skeleton.local_translations(joints.positions[rows], joints.global_rotations[rows])
    motion = JointMotion(
        skeleton,
        header.rate_hz,
        joints.local_rotations[rows].copy(),
        translations,
        joints.euler_deg[rows].copy(),
        list(joints.euler_orders),
    )
    first_s, last_s = clip.start / header.rate_hz, end / header.rate_hz
    markers = [TimeMarker(m.name, m.time_s - first_s) for m in header.markers if first_s <= m.time_s < last_s]
    return _Piece(motion, markers)


def _euler(local: FloatArray, orders: list[str]) -> FloatArray:
    angles = np.zeros((*local.shape[:2], 3))
    for j, order in enumerate(orders):
        if order:
            rotation: Any = Rotation.from_quat(local[:, j])  # scipy-stubs want a literal order
            angles[:, j] = rotation.as_euler(order, degrees=True, suppress_warnings=True)
    return angles


def _join(first: _Piece, second: _Piece, overlap: int) -> _Piece:
    a, b = first.motion, second.motion
    if a.skeleton.names != b.skeleton.names:
        raise RecipeError("clips must share one skeleton (the same joints) to be concatenated")
    if abs(a.rate_hz - b.rate_hz) > 1e-6 * a.rate_hz:
        raise RecipeError(f"clips must share one frame rate ({a.rate_hz:g} Hz and {b.rate_hz:g} Hz)")
    count_a, count_b = len(a.local_rotations), len(b.local_rotations)
    if overlap > min(count_a, count_b):
        raise RecipeError(f"a transition of {overlap} frames is longer than a clip ({count_a}, {count_b} frames)")
    root = next(i for i, joint in enumerate(a.skeleton.joints) if joint.parent < 0)
    start = count_a - overlap
    b_translations = b.translations.copy()
    b_translations[:, root, :2] += a.translations[min(start, count_a - 1), root, :2] - b.translations[0, root, :2]
    ramp = (np.arange(1, overlap + 1) / (overlap + 1))[:, None, None]
    weight = ramp * ramp * (3.0 - 2.0 * ramp)
    blended_rotations = slerp(a.local_rotations[start:], b.local_rotations[:overlap], weight)
    blended_translations = (1.0 - weight) * a.translations[start:] + weight * b_translations[:overlap]
    motion = JointMotion(
        a.skeleton,
        a.rate_hz,
        np.concatenate([a.local_rotations[:start], blended_rotations, b.local_rotations[overlap:]]),
        np.concatenate([a.translations[:start], blended_translations, b_translations[overlap:]]),
        np.concatenate([a.euler_deg[:start], _euler(blended_rotations, a.euler_orders), b.euler_deg[overlap:]]),
        a.euler_orders,
    )
    shift = start / a.rate_hz
    markers = first.markers + [TimeMarker(m.name, m.time_s + shift) for m in second.markers]
    return _Piece(motion, markers)


def compose(recipe: Recipe, load: Callable[[str], TakeData], name: str) -> TakeData:
    """The recipe's motion as a take; ``load`` reads a motion of the library by name."""
    piece = _piece(load(recipe.clips[0].motion), recipe.clips[0])
    for clip, overlap in zip(recipe.clips[1:], recipe.transitions, strict=True):
        piece = _join(piece, _piece(load(clip.motion), clip), overlap)
    data = motion_to_take(piece.motion, name, {"format": "scratchpad", "recipe": recipe.to_json()})
    data.header.markers = sorted(piece.markers, key=lambda m: m.time_s)
    return data


def recipe_toml(recipe: Recipe, rate_hz: float) -> str:
    """The recipe as ``capd motion compose`` reads one (``docs/recipes.md``): a cut node per clip
    (frames as ``"Nf"``), a concat node per join with its transition in seconds at ``rate_hz``;
    strings are quoted as JSON, which TOML reads."""
    lines = ["# A motion composed on capd's monitor scratchpad: capd motion compose THIS-FILE -o OUT.take", ""]
    body: list[str] = []
    for i, clip in enumerate(recipe.clips, 1):
        body += [
            f'[nodes."clip-{i}"]',
            'op = "cut"',
            f"inputs = [{json.dumps(clip.motion)}]",
            f'from = "{clip.start}f"',
        ]
        if clip.end is not None:
            body.append(f'to = "{clip.end}f"')
        body.append("")
    result = "clip-1"
    for i, frames in enumerate(recipe.transitions, 1):
        inputs = [result, f"clip-{i + 1}"]
        result = f"join-{i}"
        body += [
            f'[nodes."{result}"]',
            'op = "concat"',
            f"inputs = {json.dumps(inputs)}",
            f"transition = {frames / rate_hz!r}  # {frames} frames at {rate_hz:g} Hz",
            "",
        ]
    return "\n".join([*lines, f'result = "{result}"', "", *body])

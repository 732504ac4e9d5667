"""The scratchpad's recipe: what the page builds, as a recipe of the motion library; no I/O, no numerics.

A ``Recipe`` is the page's: clips (a motion of the library, from frame ``start`` to ``end``,
exclusive) joined in order, with a transition of ``frames`` frames between each pair.
``recipe_document`` turns it into a recipe of ``capd.motion.recipe`` (a ``cut`` node per clip,
a ``concat`` node per join, its transition in seconds), which ``compose`` evaluates and
``recipe_toml`` writes for ``capd motion compose``: a transition overlaps the end of one clip
with the start of the next (the result has the clips' frames less the transitions'), the next
clip placed on the floor where and facing the way the transition begins (``capd.motion.joining``).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from capd.errors import CapdError
from capd.motion.clip import from_take, to_take
from capd.motion.recipe import evaluate, parse_recipe
from capd.takes.model import TakeData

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


def recipe_document(recipe: Recipe, rate_hz: float) -> dict[str, Any]:
    """The recipe as ``capd.motion.recipe`` reads one: a cut node per clip (frames as ``"Nf"``),
    a concat node per join, its transition in seconds at ``rate_hz`` (the first clip's)."""
    nodes: dict[str, dict[str, Any]] = {}
    for i, clip in enumerate(recipe.clips, 1):
        cut: dict[str, Any] = {"op": "cut", "inputs": [clip.motion], "from": f"{clip.start}f"}
        if clip.end is not None:
            cut["to"] = f"{clip.end}f"
        nodes[f"clip-{i}"] = cut
    result = "clip-1"
    for i, frames in enumerate(recipe.transitions, 1):
        inputs = [result, f"clip-{i + 1}"]
        result = f"join-{i}"
        nodes[result] = {"op": "concat", "inputs": inputs, "transition": frames / rate_hz}
    return {"result": result, "nodes": nodes}


def compose(recipe: Recipe, load: Callable[[str], TakeData], name: str) -> TakeData:
    """The recipe's motion as a take (shaped like its first clip's); ``load`` reads a motion of the
    library by name. ``RecipeError`` with the motion library's reason when it cannot be made."""
    try:
        first = load(recipe.clips[0].motion)
        rate = from_take(first, recipe.clips[0].motion).rate_hz
        document = recipe_document(recipe, rate)
        motion = evaluate(parse_recipe(document, name), lambda motion: from_take(load(motion), motion), name)
    except CapdError as exc:
        raise RecipeError(str(exc)) from None
    return to_take(motion, first)


def recipe_toml(recipe: Recipe, rate_hz: float) -> str:
    """``recipe_document`` as the TOML file ``capd motion compose`` runs (strings quoted as JSON,
    which TOML reads)."""
    document = recipe_document(recipe, rate_hz)
    lines = [
        "# A motion composed on capd's monitor scratchpad: capd motion compose THIS-FILE -o OUT.take",
        "",
        f"result = {json.dumps(document['result'])}",
        "",
    ]
    for node, table in document["nodes"].items():
        lines.append(f"[nodes.{json.dumps(node)}]")
        lines.append(f"op = {json.dumps(table['op'])}")
        lines.append(f"inputs = {json.dumps(table['inputs'])}")
        for key in ("from", "to"):
            if key in table:
                lines.append(f"{key} = {json.dumps(table[key])}")
        if "transition" in table:
            frames = round(table["transition"] * rate_hz)
            lines.append(f"transition = {table['transition']!r}  # {frames} frames at {rate_hz:g} Hz")
        lines.append("")
    return "\n".join(lines)

"""Recipes: a tree of motion operations as a document (``docs/recipes.md``), checked and evaluated; no file I/O.

A recipe names nodes, each an operation with its inputs (files, or other nodes by name) and
its parameters, and the node whose motion is the result. ``capd motion OP …`` builds the
one-node recipe of its words, so the command line and recipes run the same code. Evaluation
loads each file once through the caller's ``load`` and reports ``(done, total, node)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from capd.errors import FormatError
from capd.motion import blending, filtering, joining, timing
from capd.motion.clip import Motion
from capd.motion.markers import add_markers, remove_markers
from capd.takes.model import TimeMarker

Load = Callable[[str], Motion]
Progress = Callable[[int, int, str], None]


@dataclass(frozen=True)
class Node:
    """One operation: ``op``, its ``inputs`` (node names or file paths) and its parameters."""

    name: str
    op: str
    inputs: tuple[str, ...]
    params: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Recipe:
    nodes: Mapping[str, Node]
    result: str
    output: str | None = None


class _Params:
    """A node's parameters, read with their types checked; problems name the node and key."""

    def __init__(self, where: str, node: Node) -> None:
        self.where = where
        self.node = node
        self.used: set[str] = set()

    def fail(self, key: str, what: str) -> FormatError:
        return FormatError(self.where, f"nodes.{self.node.name}.{key}: {what}")

    def get(self, key: str) -> Any:
        self.used.add(key)
        return self.node.params.get(key)

    def number(self, key: str, default: float | None = None) -> float:
        value = self.get(key)
        if value is None:
            if default is None:
                raise self.fail(key, f"{self.node.op} needs it")
            return default
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise self.fail(key, f"expected a number, found {value!r}")
        return float(value)

    def time(self, key: str) -> timing.TimeValue | None:
        value = self.get(key)
        if value is None or (isinstance(value, int | float | str) and not isinstance(value, bool)):
            return value
        raise self.fail(key, f"expected seconds or frames ('120f'), found {value!r}")

    def numbers(self, key: str) -> list[float] | None:
        value = self.get(key)
        if value is None:
            return None
        if not isinstance(value, list) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value
        ):
            raise self.fail(key, f"expected a list of numbers, found {value!r}")
        return [float(v) for v in value]

    def strings(self, key: str) -> list[str] | None:
        value = self.get(key)
        if value is None:
            return None
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise self.fail(key, f"expected a list of strings, found {value!r}")
        return list(value)

    def tables(self, key: str, keys: dict[str, type | tuple[type, ...]], required: set[str]) -> list[dict[str, Any]]:
        value = self.get(key)
        if value is None:
            return []
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.fail(key, "expected a list of tables")
        for number, item in enumerate(value, start=1):
            unknown = sorted(set(item) - set(keys))
            if unknown:
                raise self.fail(f"{key}[{number}]", f"unknown key {unknown[0]!r} (known: {', '.join(keys)})")
            missing = sorted(required - set(item))
            if missing:
                raise self.fail(f"{key}[{number}]", f"needs {', '.join(missing)}")
            for name, kind in keys.items():
                if name in item and (
                    isinstance(item[name], bool) != (kind is bool) or not isinstance(item[name], kind)
                ):
                    raise self.fail(f"{key}[{number}].{name}", f"expected {getattr(kind, '__name__', 'a value')}")
        return list(value)

    def flag(self, key: str) -> bool:
        value = self.get(key)
        if value is None:
            return False
        if not isinstance(value, bool):
            raise self.fail(key, f"expected true or false, found {value!r}")
        return value

    def finish(self) -> None:
        unknown = sorted(set(self.node.params) - self.used)
        if unknown:
            raise self.fail(unknown[0], f"{self.node.op} has no such parameter")


def _vector(values: Any, what: _Params, key: str) -> tuple[float, float, float]:
    if not isinstance(values, list) or len(values) != 3 or not all(isinstance(v, int | float) for v in values):
        raise what.fail(key, "expected three numbers")
    return (float(values[0]), float(values[1]), float(values[2]))


def _one(inputs: list[Motion], p: _Params) -> Motion:
    if len(inputs) != 1:
        raise p.fail("inputs", f"{p.node.op} takes one input, not {len(inputs)}")
    return inputs[0]


def _two_or_more(inputs: list[Motion], p: _Params, least: int = 2) -> list[Motion]:
    if len(inputs) < least:
        raise p.fail("inputs", f"{p.node.op} takes at least {least} inputs, not {len(inputs)}")
    return inputs


def _cut(inputs: list[Motion], p: _Params, notes: list[str]) -> Motion:
    start = p.time("from")
    return timing.cut(_one(inputs, p), 0.0 if start is None else start, p.time("to"))


def _resample(inputs: list[Motion], p: _Params, notes: list[str]) -> Motion:
    return timing.resample(_one(inputs, p), p.number("rate"))


def _filter(inputs: list[Motion], p: _Params, notes: list[str]) -> Motion:
    motion = _one(inputs, p)
    joints = p.strings("joints")
    gains = p.numbers("bands")
    cutoff = p.get("lowpass")
    if (gains is None) == (cutoff is None):
        raise p.fail("lowpass", "give either lowpass (Hz) or bands (gains), not both nor neither")
    if gains is not None:
        return filtering.bands(motion, gains, joints)
    return filtering.lowpass(motion, p.number("lowpass"), joints)


def _warp(inputs: list[Motion], p: _Params, notes: list[str]) -> Motion:
    motion = _one(inputs, p)
    keys = p.get("keys") or []
    if not isinstance(keys, list) or not all(
        isinstance(k, list) and len(k) == 2 and all(isinstance(v, int | float) and not isinstance(v, bool) for v in k)
        for k in keys
    ):
        raise p.fail("keys", "expected a list of [source, target] pairs of seconds")
    tables = p.tables(
        "displace",
        {"joint": str, "time": (int, float), "rotate": list, "move": list},
        {"joint", "time"},
    )
    displacements = [
        timing.Displacement(
            item["joint"],
            float(item["time"]),
            None if "rotate" not in item else _vector(item["rotate"], p, "displace.rotate"),
            None if "move" not in item else _vector(item["move"], p, "displace.move"),
        )
        for item in tables
    ]
    return timing.warp(motion, [(float(s), float(t)) for s, t in keys], displacements)


def _concat(inputs: list[Motion], p: _Params, notes: list[str]) -> Motion:
    motions = _two_or_more(inputs, p)
    window = p.number("transition", 0.0)
    result = motions[0]
    for other in motions[1:]:
        result = joining.concatenate(result, other, window, notes)
    return result


def _transition(inputs: list[Motion], p: _Params, notes: list[str]) -> Motion:
    motions = _two_or_more(inputs, p)
    if len(motions) != 2:
        raise p.fail("inputs", f"transition takes two inputs, not {len(motions)}")
    return joining.transition(motions[0], motions[1], p.number("window"), notes)


def _cyclify(inputs: list[Motion], p: _Params, notes: list[str]) -> Motion:
    window = p.get("window")
    return joining.cyclify(_one(inputs, p), None if window is None else p.number("window"))


def _blend(inputs: list[Motion], p: _Params, notes: list[str]) -> Motion:
    motions = _two_or_more(inputs, p, least=1)
    parts = p.tables("parts", {"operand": int, "joint": str}, {"operand", "joint"})
    return blending.blend(
        motions,
        p.numbers("weights"),
        [(int(item["operand"]) - 1, item["joint"]) for item in parts],
        p.flag("sync"),
        notes,
    )


def _mark(inputs: list[Motion], p: _Params, notes: list[str]) -> Motion:
    motion = _one(inputs, p)
    for name in p.strings("remove") or []:
        motion = remove_markers(motion, name)
    added = p.tables("add", {"name": str, "time_s": (int, float)}, {"name", "time_s"})
    return add_markers(motion, [TimeMarker(item["name"], float(item["time_s"])) for item in added])


OPERATIONS: dict[str, Callable[[list[Motion], _Params, list[str]], Motion]] = {
    "cut": _cut,
    "resample": _resample,
    "filter": _filter,
    "warp": _warp,
    "concat": _concat,
    "transition": _transition,
    "cyclify": _cyclify,
    "blend": _blend,
    "mark": _mark,
}
MARKER_OPERATIONS = ("cut", "filter", "warp", "concat", "resample", "mark")
"""What a motion of markers without rotations (a C3D file) can go through."""


def parse_recipe(document: Mapping[str, Any], where: str) -> Recipe:
    """A recipe from its TOML document; FormatError naming ``where`` and the key that is wrong."""
    unknown = sorted(set(document) - {"result", "output", "nodes"})
    if unknown:
        raise FormatError(where, f"unknown key {unknown[0]!r} (a recipe has result, output and [nodes.NAME])")
    tables = document.get("nodes")
    if not isinstance(tables, dict) or not tables:
        raise FormatError(where, "no [nodes.NAME] tables")
    nodes: dict[str, Node] = {}
    for name, table in tables.items():
        if not isinstance(table, dict):
            raise FormatError(where, f"nodes.{name}: expected a table")
        op = table.get("op")
        if op not in OPERATIONS:
            raise FormatError(where, f"nodes.{name}.op: {op!r} is not an operation ({', '.join(OPERATIONS)})")
        inputs = table.get("inputs")
        if not isinstance(inputs, list) or not inputs or not all(isinstance(i, str) and i for i in inputs):
            raise FormatError(where, f"nodes.{name}.inputs: expected a list of files or node names")
        params = {k: v for k, v in table.items() if k not in ("op", "inputs")}
        nodes[name] = Node(name, op, tuple(inputs), params)
    used = {i for node in nodes.values() for i in node.inputs if i in nodes}
    result = document.get("result")
    if result is None:
        tops = [name for name in nodes if name not in used]
        if len(tops) != 1:
            raise FormatError(where, f'say which node is the result (result = "…"); unused nodes: {", ".join(tops)}')
        result = tops[0]
    if not isinstance(result, str) or result not in nodes:
        raise FormatError(where, f"result: {result!r} is not a node")
    output = document.get("output")
    if output is not None and not isinstance(output, str):
        raise FormatError(where, "output: expected a file name")
    recipe = Recipe(nodes, result, output)
    order(recipe, where)
    return recipe


def order(recipe: Recipe, where: str) -> list[str]:
    """The result's nodes, each after the nodes it uses; FormatError on a cycle."""
    done: list[str] = []
    visiting: list[str] = []

    def visit(name: str) -> None:
        if name in done:
            return
        if name in visiting:
            cycle = " → ".join([*visiting[visiting.index(name) :], name])
            raise FormatError(where, f"nodes use each other in a cycle: {cycle}")
        visiting.append(name)
        for item in recipe.nodes[name].inputs:
            if item in recipe.nodes:
                visit(item)
        visiting.pop()
        done.append(name)

    visit(recipe.result)
    return done


def files(recipe: Recipe, where: str) -> list[str]:
    """The files the result needs, in the order they are first used."""
    found: list[str] = []
    for name in order(recipe, where):
        found += [i for i in recipe.nodes[name].inputs if i not in recipe.nodes and i not in found]
    return found


def evaluate(
    recipe: Recipe, load: Load, where: str, progress: Progress | None = None, notes: list[str] | None = None
) -> Motion:
    """The result's motion: every node it needs run once, in order, on motions from ``load``."""
    notes = notes if notes is not None else []
    steps = order(recipe, where)
    loaded: dict[str, Motion] = {}
    made: dict[str, Motion] = {}
    for done, name in enumerate(steps):
        if progress is not None:
            progress(done, len(steps), name)
        node = recipe.nodes[name]
        inputs = []
        for item in node.inputs:
            if item in made:
                inputs.append(made[item])
            else:
                if item not in loaded:
                    loaded[item] = load(item)
                inputs.append(loaded[item])
        if node.op not in MARKER_OPERATIONS and any(not m.rotates for m in inputs):
            raise FormatError(
                next(m.name for m in inputs if not m.rotates),
                f"{node.op} needs rotations (joints or sensors); markers take {', '.join(MARKER_OPERATIONS)}",
            )
        params = _Params(where, node)
        motion = OPERATIONS[node.op](inputs, params, notes)
        params.finish()
        made[name] = motion.replace(name=f"{where}:{name}") if len(steps) > 1 else motion
    if progress is not None:
        progress(len(steps), len(steps), recipe.result)
    return made[recipe.result]


def single(op: str, inputs: Sequence[str], params: Mapping[str, Any]) -> Recipe:
    """The one-node recipe of a command line's operation."""
    node = Node(op, op, tuple(inputs), {k: v for k, v in params.items() if v is not None})
    return Recipe({op: node}, op)

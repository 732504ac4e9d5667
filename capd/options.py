"""Typed option tables: a TOML table checked against a frozen dataclass; no file reading here.

Every device family, stage and output declares its options as a frozen dataclass whose field
types are plain (``int``, ``float``, ``str``, ``bool``, ``Literal[...]``, ``list[...]``,
``tuple[...]`` of those, or ``X | None``). ``parse_options`` checks a table against it and
returns every problem at once, each naming the key path, so ``capd check`` can list them all.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from capd.errors import Problem

T = TypeVar("T")

_TYPE_NAMES = {int: "an integer", float: "a number", str: "a string", bool: "true or false"}


def _describe(tp: Any) -> str:
    if tp in _TYPE_NAMES:
        return _TYPE_NAMES[tp]
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (list, tuple):
        return "a list of " + _describe(get_args(tp)[0]).removeprefix("a ").removeprefix("an ") + "s"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in get_args(tp) if a is not type(None))
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, where: str, problems: list[Problem]) -> Any:
    """Check ``value`` against ``tp``; return it (lists as tuples when ``tp`` is a tuple)."""
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in get_args(tp) if a is not type(None)]
        for option in options:
            trial: list[Problem] = []
            converted = _convert(value, option, where, trial)
            if not trial:
                return converted
        problems.append(Problem(where, f"expected {_describe(tp)}, got {value!r}"))
        return None
    if origin is Literal:
        if value not in get_args(tp):
            problems.append(Problem(where, f"expected {_describe(tp)}, got {value!r}"))
        return value
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            problems.append(Problem(where, f"expected a table, got {value!r}"))
        return value
    if origin in (list, tuple):
        if not isinstance(value, list):
            problems.append(Problem(where, f"expected {_describe(tp)}, got {value!r}"))
            return value
        item_type = get_args(tp)[0]
        items = [_convert(v, item_type, f"{where}[{i}]", problems) for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            problems.append(Problem(where, f"expected a finite number, got {value!r}"))
            return value
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            problems.append(Problem(where, f"expected an integer, got {value!r}"))
        return value
    if tp in (str, bool):
        if not isinstance(value, tp):
            problems.append(Problem(where, f"expected {_describe(tp)}, got {value!r}"))
        return value
    raise TypeError(f"unsupported option type {tp!r}")


def parse_options(
    cls: type[T], table: Mapping[str, Any], where: str, ignore: frozenset[str] = frozenset()
) -> tuple[T | None, list[Problem]]:
    """Build ``cls`` from ``table``; return it (None on any problem) and every problem found.

    Keys in ``ignore`` belong to the caller (for example a device's ``name`` and ``driver``).
    A dataclass may define ``check(self) -> list[Problem]`` for rules across fields.
    """
    if not isinstance(table, Mapping):
        return None, [Problem(where, f"expected a table, got {table!r}")]
    problems: list[Problem] = []
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    values: dict[str, Any] = {}
    for key, value in table.items():
        if key in ignore:
            continue
        if key not in fields:
            known = ", ".join(sorted(fields)) or "none"
            problems.append(Problem(f"{where}.{key}", f"unknown key (known keys: {known})"))
            continue
        values[key] = _convert(value, hints[key], f"{where}.{key}", problems)
    for name, field in fields.items():
        missing = field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING
        if missing and name not in values:
            problems.append(Problem(f"{where}.{name}", "missing (required)"))
    instance = cls(**values) if not problems else _with_good_values(cls, values, problems, where)
    check = getattr(instance, "check", None)
    if check is not None:
        flagged = {p.where for p in problems}
        found = (Problem(f"{where}.{p.where}" if p.where else where, p.what) for p in check())
        problems.extend(p for p in found if p.where not in flagged)  # one line per key
    return (None if problems else instance), problems


def _with_good_values(cls: type[T], values: dict[str, Any], problems: list[Problem], where: str) -> T | None:
    """``cls`` from the values that had no problem (defaults for the others), so its own ``check``
    still runs and a file's problems are all found in one pass; None when that cannot be built."""
    bad = {p.where.removeprefix(f"{where}.").split("[", 1)[0].split(".", 1)[0] for p in problems}
    try:
        return cls(**{key: value for key, value in values.items() if key not in bad})
    except (TypeError, ValueError):  # a required key is among the bad ones
        return None

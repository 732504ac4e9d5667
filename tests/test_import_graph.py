"""capd's import graph: no cycle, no arrow up the layers docs/design.md draws, and a ``capd --version``
that loads nothing heavy (asserted on ``sys.modules`` in a fresh process, not on time)."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "capd"

# Top to bottom, as docs/design.md draws them: a module may import its own layer and those below.
LAYERS: list[tuple[str, ...]] = [
    ("capd.cli", "capd.commands"),
    ("capd.control", "capd.discovery"),
    ("capd.pipeline",),
    ("capd.rig",),
    ("capd.config",),
    ("capd.assembly", "capd.optical", "capd.stages", "capd.outputs", "capd.simulators"),
    ("capd.motion",),
    ("capd.rig_context", "capd.donors", "capd.processing", "capd.drivers", "capd.takes", "capd.formats"),
    ("capd.ring", "capd.skeleton", "capd.sections", "capd.options", "capd.frame", "capd.clock", "capd.errors"),
]
# Cycles through ``if TYPE_CHECKING:`` imports only, which Python never runs; owned by the drivers branch.
TYPING_ONLY_CYCLES = [{"capd.simulators.faults", "capd.simulators.pty"}]


def _modules() -> dict[str, Path]:
    found: dict[str, Path] = {}
    for folder, _, files in os.walk(ROOT, followlinks=True):
        for name in files:
            if name.endswith(".py"):
                path = Path(folder) / name
                parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
                found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


MODULES = _modules()


def _imports(name: str, path: Path, *, typing: bool) -> set[str]:
    """The capd modules ``name`` imports at module level (with ``if TYPE_CHECKING:`` blocks when
    ``typing``), each with the packages Python runs on the way; not imports inside functions."""
    named: set[str] = set()

    def visit(body: list[ast.stmt]) -> None:
        for node in body:
            if isinstance(node, ast.Import):
                named.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                for alias in node.names:
                    sub = f"{node.module}.{alias.name}"
                    named.add(sub if sub in MODULES else node.module)
            elif isinstance(node, ast.If):
                checking = isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"
                if typing or not checking:
                    visit(node.body)
                visit(node.orelse)
            elif isinstance(node, ast.Try):
                visit(node.body)

    visit(ast.parse(path.read_text(encoding="utf-8")).body)
    result: set[str] = set()
    for target in named:
        parts = target.split(".")
        for end in range(1, len(parts) + 1):
            module = ".".join(parts[:end])
            if module in MODULES and module != name and not name.startswith(module + "."):
                result.add(module)
    return result


def _cycles(graph: dict[str, set[str]]) -> list[set[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[set[str]] = []
    for start, targets in graph.items():
        if start in index:
            continue
        work = [(start, iter(sorted(targets)))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(component)
    return found


def _layer(module: str) -> int | None:
    for depth, prefixes in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return depth
    return None


@pytest.mark.slow
def test_the_runtime_import_graph_has_no_cycle() -> None:
    graph = {name: _imports(name, path, typing=False) for name, path in MODULES.items()}
    assert _cycles(graph) == []


@pytest.mark.slow
def test_with_type_only_imports_the_only_cycles_are_the_known_ones() -> None:
    graph = {name: _imports(name, path, typing=True) for name, path in MODULES.items()}
    assert [c for c in _cycles(graph) if c not in TYPING_ONLY_CYCLES] == []


@pytest.mark.slow
def test_no_module_imports_a_layer_above_its_own() -> None:
    upward = []
    for name, path in MODULES.items():
        own = _layer(name)
        if own is None:
            continue
        for target in _imports(name, path, typing=True):
            theirs = _layer(target)
            if theirs is not None and theirs < own:
                upward.append(f"{name} -> {target}")
    assert upward == []


def test_the_config_imports_no_service_and_the_pipeline_builds_none() -> None:
    config = _imports("capd.config", MODULES["capd.config"], typing=True)
    assert not {m for m in config if m.startswith(("capd.control", "capd.discovery", "capd.pipeline"))}
    pipeline = _imports("capd.pipeline", MODULES["capd.pipeline"], typing=True)
    assert not {m for m in pipeline if m.startswith(("capd.control", "capd.discovery", "capd.commands"))}


def test_capd_version_loads_no_numerics_and_no_http_server() -> None:
    probe = (
        "import contextlib, io, json, sys\n"
        "from capd.cli import main\n"
        "with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()):\n"
        "    main(['--version'])\n"
        "print(json.dumps(sorted(sys.modules)))\n"
    )
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True)
    loaded = set(json.loads(result.stdout.splitlines()[-1]))
    heavy = {"numpy", "numba", "http.server", "zeroconf", "capd.control.http", "capd.config", "capd.pipeline"}
    assert loaded & heavy == set()

"""The house rule as a test: rooms import only rooms below them, counting imports inside functions.

The graph is read from the source (AST, every ``import`` and ``from ... import``, at any depth),
never from what happens to be loaded, so an import hidden in a function counts like any other.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "causalvad"  # tests/test_house.py -> the repository

# Floors, bottom to top: a room may import its own floor and those below it.
FLOORS = ("base", "data", "viz", "model", "model.sparse", "scis", "world", "engine", "eval", "sim", "audit",
          "reproduce", "cli")
BASE_MODULES = ("causalvad", "atomic", "config", "errors", "filenames", "geometry", "hashing", "jsonfile", "lazy",
                "threads")
MAX_LINES = 450
# What a room's docstring calls the floors it imports ("Imports: eval/, world/ ... and the base floor").
DOC_NAMES = {"data/": "data", "viz/": "viz", "model/": "model", "model/sparse/": "model.sparse", "scis/": "scis",
             "world/": "world", "engine/": "engine", "eval/": "eval", "sim/": "sim", "audit/": "audit",
             "reproduce/": "reproduce", "base floor": "base"}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def room_of(module: str) -> str:
    parts = module.split(".")
    if len(parts) == 1 or (len(parts) == 2 and parts[1] in BASE_MODULES):
        return "base"
    if parts[1] == "__main__":
        return "cli"
    if parts[1] == "model" and len(parts) > 2 and parts[2] == "sparse":
        return "model.sparse"
    return parts[1]


def imports_of(path: Path) -> list[tuple[str, int]]:
    """(imported causalvad module, line) for every import in ``path``, relative ones resolved."""
    module = module_name(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.append((target, node.lineno))
    return [(t, line) for t, line in found if t == "causalvad" or t.startswith("causalvad.")]


def room_graph(package: Path = PACKAGE) -> dict[str, dict[str, list[str]]]:
    """{room: {imported room: ['file:line', ...]}} over every import of the package."""
    graph: dict[str, dict[str, list[str]]] = {}
    for path in sorted(package.rglob("*.py")):
        source_room = room_of(module_name(path))
        graph.setdefault(source_room, {})
        for target, line in imports_of(path):
            target_room = room_of(target)
            if target_room != source_room:
                graph[source_room].setdefault(target_room, []).append(f"{path.relative_to(package.parent)}:{line}")
    return graph


def find_cycle(graph: dict[str, dict]) -> list[str] | None:
    """A cycle of rooms, or None."""
    state: dict[str, int] = {}

    def visit(room, trail):
        state[room] = 1
        for nxt in graph.get(room, {}):
            if state.get(nxt) == 1:
                return trail[trail.index(nxt):] + [nxt] if nxt in trail else [room, nxt]
            if state.get(nxt) is None:
                found = visit(nxt, trail + [nxt])
                if found:
                    return found
        state[room] = 2
        return None

    for room in graph:
        if state.get(room) is None:
            found = visit(room, [room])
            if found:
                return found
    return None


def climbing_imports(graph: dict[str, dict[str, list[str]]]) -> list[str]:
    """Every import of a room from a room on a higher floor (or from no known room)."""
    bad = []
    for room, targets in graph.items():
        for target, where in targets.items():
            if room not in FLOORS or target not in FLOORS or FLOORS.index(target) > FLOORS.index(room):
                bad += [f"{w}: {room} imports {target}" for w in where]
    return bad


def test_the_room_graph_is_acyclic_and_no_import_climbs_a_floor():
    graph = room_graph()
    assert set(graph) <= set(FLOORS), f"rooms without a floor: {sorted(set(graph) - set(FLOORS))}"
    assert find_cycle(graph) is None, f"the rooms import in a circle: {' -> '.join(find_cycle(graph))}"
    assert climbing_imports(graph) == []


def test_the_checks_catch_a_climbing_import_inside_a_function(tmp_path):
    """The rule bites: an in-function import from world/ up into sim/ is found, and so is the circle."""
    for room in ("world", "sim"):
        (tmp_path / "causalvad" / room).mkdir(parents=True)
        (tmp_path / "causalvad" / room / "__init__.py").write_text("")
    (tmp_path / "causalvad" / "__init__.py").write_text("")
    (tmp_path / "causalvad" / "sim" / "env.py").write_text("from causalvad.world import frames\n")
    (tmp_path / "causalvad" / "world" / "frames.py").write_text("def f():\n    from causalvad.sim import env\n")
    global PACKAGE
    saved, PACKAGE = PACKAGE, tmp_path / "causalvad"
    try:
        graph = room_graph(PACKAGE)
    finally:
        PACKAGE = saved
    assert find_cycle(graph) is not None
    assert climbing_imports(graph) == ["causalvad/world/frames.py:2: world imports sim"]


def _rooms_named(doc: str) -> set[str]:
    line = re.search(r"^Imports:(.*?)(?:\.\s|\.$|\n\n)", doc, re.S | re.M)
    assert line, "the docstring has no 'Imports:' sentence"
    text = line.group(1)
    if "every floor below" in text:
        text = text.split("(", 1)[-1]
    return {room for name, room in DOC_NAMES.items() if re.search(rf"(?<![\w/]){re.escape(name)}", text)}


@pytest.mark.parametrize("room", [r for r in FLOORS if r != "base"])
def test_each_room_says_what_it_imports_and_it_is_true(room):
    init = PACKAGE.joinpath(*room.split(".")) / "__init__.py"
    doc = ast.get_docstring(ast.parse(init.read_text())) or ""
    stated = _rooms_named(doc)
    below = set(FLOORS[: FLOORS.index(room)])
    used = set(room_graph().get(room, {}))
    assert stated <= below, f"{init} names rooms that are not below it: {sorted(stated - below)}"
    assert used <= stated, f"{init} imports rooms its docstring does not name: {sorted(used - stated)}"


def test_no_file_is_longer_than_the_house_allows():
    long = {str(p.relative_to(PACKAGE.parent)): n for p in PACKAGE.rglob("*.py")
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert long == {}


def test_an_import_inside_a_function_says_why():
    """Imports go at the top unless the dependency is optional or heavy for a command that does not
    need it; such an import carries a comment (on its line or the line above) that says which."""
    silent = []
    for path in sorted(PACKAGE.rglob("*.py")):
        lines = path.read_text().splitlines()
        for fn in ast.walk(ast.parse("\n".join(lines))):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(fn):
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    text = lines[node.lineno - 1: node.end_lineno]
                    above = lines[node.lineno - 2].strip() if node.lineno > 1 else ""
                    if not any("#" in t for t in text) and not above.startswith("#"):
                        silent.append(f"{path.relative_to(PACKAGE.parent)}:{node.lineno}")
    assert sorted(set(silent)) == []

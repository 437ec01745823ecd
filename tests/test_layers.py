"""The house's rules, read from the source: every import (module level or inside a function)
runs downwards through the layers, and no module imports one that imports it back."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "pbf_cli"

# Lowest first. A module may import its own layer or any layer below it, never one above.
LAYERS = [
    ("errors", "__init__"),             # what every layer raises; imports nothing of pbf
    ("solver",),                        # Taichi kernels: arrays in, arrays out; no files, TOML
    ("geometry",),                      # shapes as solids, seeding, motion schedules (numpy)
    ("scene",),                         # the schema and its reading
    ("sim",),                           # the frame loop around the solver, guard, metrics
    ("io",),                            # files: PLY, manifest, checkpoints, locks, verify
    ("job",),                           # an output folder around one run
    ("measure", "look", "farm"),        # the library behind bench/validate-physics/probe, ...
    ("commands", "__main__"),           # click, thin; nothing imports it
]
RANK = {room: k for k, rooms in enumerate(LAYERS) for room in rooms}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def room(module: str) -> str:
    return module.split(".")[1] if "." in module else "__init__"


def imports_of(path: Path) -> set[str]:
    """The pbf_cli modules a file imports, relative imports resolved."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):  # annotations only: nothing runs at import time
        if isinstance(node, ast.If) and ast.unparse(node.test) in ("TYPE_CHECKING",
                                                                   "typing.TYPE_CHECKING"):
            node.body = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.startswith("pbf_cli"):
                for alias in node.names:  # `from . import x` may name a module
                    sub = f"{target}.{alias.name}"
                    found.add(sub if (PACKAGE.parent / sub.replace(".", "/")).with_suffix(".py")
                              .exists() or (PACKAGE.parent / sub.replace(".", "/")).is_dir()
                              else target)
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("pbf_cli")}
    found.discard(name)
    return found


GRAPH = {module_name(p): imports_of(p) for p in sorted(PACKAGE.rglob("*.py"))}


def test_every_module_is_seen_and_has_a_layer():
    assert len(GRAPH) > 50
    assert {room(m) for m in GRAPH} <= set(RANK), sorted({room(m) for m in GRAPH} - set(RANK))


@pytest.mark.parametrize("module", sorted(GRAPH))
def test_imports_run_downwards(module):
    upward = sorted(t for t in GRAPH[module] if RANK[room(t)] > RANK[room(module)])
    assert not upward, f"{module} imports a higher layer: {upward}"


def test_no_import_circles():
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for t in sorted(GRAPH.get(m, ())):
            if state.get(t) == 1:
                raise AssertionError("import circle: " + " -> ".join(stack[stack.index(t):] + [t]))
            if t in GRAPH and state.get(t) is None:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            visit(m)


def test_commands_are_imported_by_nothing_below():
    users = sorted(m for m, targets in GRAPH.items()
                   if room(m) != "commands" and room(m) != "__main__"
                   and any(room(t) == "commands" for t in targets))
    assert not users, users

"""The import graph of the four packages has no circle.

Every ``import`` and ``from ... import`` statement of every module under learning/, robot/,
proto/ and service/ is an edge, wherever it stands (module level, inside a function, under
``TYPE_CHECKING``): a lazy import is still a dependency, and the circle this test guards against
(node → components → recorder, library, learner, executor → node) ran through one. A circle is a
strongly connected component of more than one module (or a module importing itself).
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
FOLDERS = {"learning": "skillcell.learning", "robot": "skillcell.robot",
           "proto": "skillcell.proto", "service": "skillcell.service"}  # fmt: skip


def module_files(root: Path = ROOT) -> dict[str, Path]:
    """Dotted module name → file, for every module of the four packages."""
    modules = {}
    for folder, package in FOLDERS.items():
        for path in sorted((root / folder).rglob("*.py")):
            parts = path.relative_to(root / folder).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join((package, *parts))] = path
    return modules


def imported_names(path: Path, module: str, is_package: bool) -> Iterable[str]:
    """Every dotted name an import statement of ``path`` may load (module or module.attribute)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            yield base
            for alias in node.names:
                yield f"{base}.{alias.name}"  # ``from pkg import submodule``


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """Module → the modules of the four packages it imports."""
    files = module_files(root)
    graph: dict[str, set[str]] = {}
    for module, path in files.items():
        targets = set()
        for name in imported_names(path, module, path.name == "__init__.py"):
            if name in files and name != module:
                targets.add(name)
            elif name == module:
                targets.add(name)  # a module importing itself is a circle too
        graph[module] = targets
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module, or a self-import (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0

    def visit(start: str) -> None:
        nonlocal counter
        # Iterative depth-first search: (node, iterator over its successors).
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, successors = work[-1]
            advanced = False
            for successor in successors:
                if successor not in index:
                    index[successor] = low[successor] = counter
                    counter += 1
                    stack.append(successor)
                    on_stack.add(successor)
                    work.append((successor, iter(sorted(graph[successor]))))
                    advanced = True
                    break
                if successor in on_stack:
                    low[node] = min(low[node], index[successor])
            if advanced:
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1 or node in graph[node]:
                    found.append(sorted(component))

    for module in sorted(graph):
        if module not in index:
            visit(module)
    return found


def test_the_graph_sees_the_packages_and_their_edges() -> None:
    graph = import_graph()
    assert "skillcell.service.node.service" in graph and "skillcell.learning.crf" in graph
    # The node depends on the core, never on the components it starts.
    assert "skillcell.service.node.context" in graph["skillcell.service.node.service"]
    assert "skillcell.service.node.components" not in graph["skillcell.service.node.service"]
    assert "skillcell.service.node.service" in graph["skillcell.service.commands.serve"]


def test_circles_are_found() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a", "d"}, "e": set()}
    assert circles(graph) == [["a", "b", "c"], ["d"]]


def test_the_import_graph_has_no_circle() -> None:
    assert circles(import_graph()) == []

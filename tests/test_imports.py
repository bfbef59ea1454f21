"""No import circles among the robocell modules: the graph of their imports, read from the source with ast,
has no cycle. Imports at module level and those inside functions (deferred) are checked alike: a deferred
import that closes a circle still couples the two modules both ways."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

from tests.helpers import REPO, pyproject

ROOT = REPO


def module_files() -> dict[str, Path]:
    """Module name -> source file of every robocell module, from pyproject's package-dir mapping."""
    package_dirs = pyproject()["tool"]["setuptools"]["package-dir"]
    modules = {}
    for package, folder in package_dirs.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = path.relative_to(ROOT / folder).with_suffix("").parts
            name = ".".join((package, *parts))
            modules[name.removesuffix(".__init__")] = path
    return modules


def imported_modules(tree: ast.AST, modules: set[str]) -> set[str]:
    """The robocell modules an AST imports: ``import a.b`` and ``from a import b`` (b a module or a name)."""
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name in modules)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                target = f"{node.module}.{alias.name}"
                found.add(target if target in modules else node.module)
    return found & modules


@functools.cache
def import_graph() -> dict[str, set[str]]:
    modules = module_files()
    return {
        name: imported_modules(ast.parse(path.read_text()), set(modules)) - {name} for name, path in modules.items()
    }


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of nodes (first == last), or None (depth-first search)."""
    state: dict[str, str] = {}  # "open" while on the stack, "done" after
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == "open":
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = "done"
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_find_cycle_finds_one_and_only_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]


def test_the_graph_sees_the_known_edges():
    graph = import_graph()
    assert "robocell.services.zenoh_session" in graph["robocell.services.security"]
    assert "robocell.lfd.mpgpr" in graph["robocell.lfd.skill"]
    assert len(graph) > 50


def test_no_import_circles_among_robocell_modules():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import circle: " + " -> ".join(cycle)

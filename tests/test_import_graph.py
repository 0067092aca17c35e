"""The modules of mr_strut_model import one another without a cycle.

The graph is read from the source with ``ast``, not by importing: every ``import`` and ``from ... import``
statement counts, at module level and inside functions alike, so a cycle cannot hide behind an import
moved into a function.  An edge goes from a module to each mr_strut_model module it names (``from .x
import y`` names ``x.y`` when that is a module, else ``x``).

Which modules must form an acyclic graph is ``CHECKED``: the whole package (the effect registry
never runs the model: the neutrality check of plug-ins lives above it, in ``plugins``).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = "mr_strut_model"
ROOT = Path(__file__).resolve().parents[1] / "src" / "mr_strut_model" / PACKAGE
# module-name prefixes whose import graph must be acyclic
CHECKED = (PACKAGE,)


def module_files(root: Path = ROOT) -> dict[str, Path]:
    """{dotted module name: source file} of the package (a package is named by its ``__init__.py``)."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def imported_modules(name: str, path: Path, known: set[str]) -> set[str]:
    """The package's modules that module ``name`` imports anywhere in its source (module and function level)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:  # ``import a.b.c`` of a non-module attribute: its module
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    files = module_files(root)
    known = set(files)
    return {name: imported_modules(name, path, known) for name, path in files.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle [a, b, ..., a] of the graph, or None (depth-first search, deterministic order)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def restricted(graph: dict[str, set[str]], prefixes: tuple[str, ...]) -> dict[str, set[str]]:
    """The subgraph of the modules named by ``prefixes`` (a prefix names itself and its submodules)."""
    def inside(m: str) -> bool:
        return any(m == p or m.startswith(p + ".") for p in prefixes)

    return {m: {t for t in ts if inside(t)} for m, ts in graph.items() if inside(m)}


def test_the_graph_is_read_from_the_source():
    graph = import_graph()
    wb = f"{PACKAGE}.workbench"
    assert f"{wb}.identify" in graph and f"{wb}.signals" in graph
    # a module-level import and a relative import of a sibling module are both seen
    assert f"{wb}.run_inputs" in graph[f"{wb}.identify"]
    assert f"{wb}.signals" in graph[f"{wb}.metrics"]
    # a function-level import counts too (diagnose imports identify inside a method)
    assert f"{wb}.identify" in graph[f"{wb}.diagnose"]


def test_find_cycle_reports_the_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


@pytest.mark.parametrize("prefix", CHECKED)
def test_no_import_cycle(prefix):
    cycle = find_cycle(restricted(import_graph(), (prefix,)))
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])

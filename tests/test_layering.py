"""The import graph of the package: no cycles, and dependencies only along the layering
(ARCHITECTURE: catalog and ingest import nothing of ours; capture may use derive; workflows
binds everything)."""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import REPO

PACKAGES = ("catalog", "ingest", "capture", "derive", "synthesize", "workflows")
# Which of our packages each may import (besides itself).
ALLOWED = {
    "catalog": set(),
    "ingest": set(),
    "derive": {"ingest"},
    "capture": {"ingest", "derive"},   # one Isomap and one sweep-and-prune, derive's
    "synthesize": {"ingest", "derive"},
    "workflows": {"catalog", "ingest", "capture", "derive", "synthesize"},
}


def _module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return "pdbv." + ".".join(parts)


def _is_type_checking(node: ast.If) -> bool:
    return isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING" or \
        isinstance(node.test, ast.Attribute) and node.test.attr == "TYPE_CHECKING"


def import_graph() -> dict[str, set[str]]:
    """Module -> our modules it imports (at module level or inside functions; not under
    TYPE_CHECKING)."""
    modules = {_module_name(p): p for pkg in PACKAGES for p in (REPO / pkg).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        tree = ast.parse(path.read_text())
        skip = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If) and _is_type_checking(node)
                for n in ast.walk(node)}
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        deps = set()
        for node in ast.walk(tree):
            if id(node) in skip:
                continue
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = package.split(".")
                    base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            else:
                continue
            deps |= {t for t in targets if t in modules and t != name}
        graph[name] = deps
    return graph


def test_dependencies_follow_the_layering():
    wrong = []
    for module, deps in import_graph().items():
        own = module.split(".")[1]
        for dep in deps:
            other = dep.split(".")[1]
            if other != own and other not in ALLOWED[own]:
                wrong.append(f"{module} imports {dep}")
    assert wrong == []


def test_the_import_graph_has_no_cycles():
    graph = import_graph()
    cycles, state = [], {}

    def visit(node, path):
        state[node] = "open"
        for dep in sorted(graph[node]):
            if state.get(dep) == "open":
                cycles.append(" -> ".join(path[path.index(dep):] + [dep]) if dep in path else f"{node} -> {dep}")
            elif dep not in state:
                visit(dep, path + [dep])
        state[node] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert cycles == []

"""The layout's promises, read from the code itself: imports only run down the three floors
(pipeline -> workers -> tasks) and no module imports itself back through others.

Every `import` / `from ... import` statement counts, at module level or inside a function
(a lazy import is still a dependency). `from package import name` counts as an import of
`package.name` when that is a module, else of `package`.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FLOORS = {"pipeline": 2, "workers": 1, "tasks": 0}  # a module may import its floor or below


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for top in FLOORS for p in sorted((ROOT / top).rglob("*.py"))}


def import_graph() -> dict[str, set[str]]:
    """module -> the project modules it imports (package __init__ counts as the package)."""
    modules = _modules()
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: resolve against this module's package
                    package = name.split(".") if is_package else name.split(".")[:-1]
                    base = ".".join(package[:len(package) - node.level + 1])
                    base = f"{base}.{node.module}" if node.module else base
                else:
                    base = node.module or ""
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    targets.add(sub if sub in modules else base)
        graph[name] = {t for t in targets if t in modules and t != name}
    return graph


def _floor(module: str) -> int:
    return FLOORS[module.split(".")[0]]


def upward_imports(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    return sorted((a, b) for a, targets in graph.items() for b in targets
                  if _floor(b) > _floor(a))


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return cycles


def test_the_graph_is_read():
    graph = import_graph()
    assert "workers.job_spec" in graph["workers.fleet"]
    assert "tasks.records" in graph["tasks.backend_cpu"]
    assert "workers.allocation" in graph["pipeline.config.schema"]


def test_no_import_runs_up_a_floor():
    assert upward_imports(import_graph()) == []


def test_no_import_circle():
    assert import_cycles(import_graph()) == []


def test_the_checks_catch_what_they_look_for():
    graph = {"tasks.a": {"workers.b"}, "workers.b": {"workers.c"}, "workers.c": {"workers.b"}}
    assert upward_imports(graph) == [("tasks.a", "workers.b")]
    assert import_cycles(graph) == [["workers.b", "workers.c"]]

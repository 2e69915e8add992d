"""No import circle among the project's modules (``iters`` and ``iters_worker``), read from the source.

Every ``import`` counts, including those inside functions and under ``TYPE_CHECKING``: a module that has
to import another lazily to avoid a circle is the smell this test is for.
"""
from __future__ import annotations

import ast
import graphlib
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"iters": ROOT / "backend/src/iters", "iters_worker": ROOT / "worker/src/iters_worker"}


def _modules() -> dict[str, Path]:
    out: dict[str, Path] = {}
    for root in PACKAGES.values():
        for f in root.rglob("*.py"):
            parts = list(f.relative_to(root.parent).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = f
    return out


def _project_module(name: str, modules: dict[str, Path]) -> str | None:
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def import_graph() -> dict[str, set[str]]:
    """module -> the project modules it imports (``from pkg import mod`` names the submodule)."""
    modules = _modules()
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            else:
                continue
            deps |= {m for t in targets if (m := _project_module(t, modules))}
        deps.discard(name)
        graph[name] = deps
    return graph


def circle(graph: dict[str, set[str]]) -> list[str]:
    """One import circle of ``graph`` (first module repeated at the end), or [] if there is none."""
    try:
        graphlib.TopologicalSorter(graph).prepare()
    except graphlib.CycleError as e:
        return list(e.args[1])
    return []


def test_the_graph_reads_the_project() -> None:
    graph = import_graph()
    assert "iters.core.augment" in graph["iters.core.loop"]
    assert "iters_worker.pipeline" in graph["iters_worker.tasks"]
    assert sorted(set(circle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}))) == ["a", "b", "c"]
    assert circle({"a": {"b"}, "b": set()}) == []


def test_no_import_circle() -> None:
    assert circle(import_graph()) == []

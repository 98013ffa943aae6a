"""The runtime's imports point one way: no import cycle, and no library module imports a command-line module.

Counted with grimp (import-linter's graph): every ``import`` of one ``ldvrl_runtime`` module by another, at
module level or inside a function, is an edge; a cycle is a strongly connected group of more than one module.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

grimp = pytest.importorskip("grimp", reason="grimp comes with import-linter (pip install import-linter)")

ROOT = Path(__file__).resolve().parents[2]
#: The command-line modules: only each other (and entry points) may import them.
CLI_MODULES = {"ldvrl_runtime.cli", "ldvrl_runtime.cli_errors"}


def _edges() -> dict[str, set[str]]:
    g = grimp.build_graph("ldvrl_runtime")
    return {m: set(g.find_modules_directly_imported_by(m)) for m in g.modules if m.startswith("ldvrl_runtime")}


def _cycles(adj: dict[str, set[str]]) -> list[set[str]]:
    """Strongly connected groups of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(adj.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = set()
            while True:
                w = stack.pop()
                on.discard(w)
                group.add(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(group)

    for v in sorted(adj):
        if v not in index:
            visit(v)
    return out


def test_the_runtime_has_no_import_cycle():
    assert _cycles(_edges()) == []


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [{"a", "b", "c"}]


def test_no_runtime_library_module_imports_a_command_line_module():
    adj = _edges()
    assert sorted((m, c) for m, deps in adj.items() if m not in CLI_MODULES for c in deps & CLI_MODULES) == []


@pytest.mark.parametrize("folder", ["ldvrl_bench/data", "ldvrl_bench/yolo"])
def test_toolkit_library_modules_import_no_command_line_module(folder):
    """A library module (any depth of import) never names ``ldvrl_runtime.cli*`` or ``ldvrl_bench.cli``."""
    bad = []
    for p in sorted((ROOT / folder).rglob("*.py")):
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]  # from ldvrl_runtime import cli
            else:
                continue
            bad += [f"{p.relative_to(ROOT)}: {n}" for n in names
                    if n in CLI_MODULES or n == "ldvrl_bench.cli" or n.startswith("ldvrl_bench.cli.")]
    assert bad == []

"""The import contract of docs/architecture.md, checked: import-linter's contracts in pyproject.toml pass (and
fail on a planted violation), no module is part of an import circle, our own modules are never looked up with
importlib, and below the command line our own modules are imported at the top of the file (a function-local
import is for an optional heavy dependency only), so the graph a reader sees is the one that runs."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"ldvrl_bench": ROOT / "ldvrl_bench", "ldvrl_runtime": ROOT / "runtime" / "ldvrl_runtime"}
LINT = [sys.executable, "-c", "import sys; from importlinter.cli import lint_imports_command; "
        "sys.exit(lint_imports_command())"]


def _lint(cwd: Path, pythonpath: Path) -> subprocess.CompletedProcess[str]:
    env = {"PYTHONPATH": str(pythonpath), "PATH": "/usr/bin:/bin"}
    return subprocess.run(LINT, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def _copy_tree(tmp: Path) -> Path:
    """The packages and the contracts, copied to ``tmp`` (importable from there, before the installed ones)."""
    for name, src in PACKAGES.items():
        shutil.copytree(src, tmp / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp / "pyproject.toml")
    return tmp


def test_the_contracts_hold_on_this_tree(tmp_path):
    res = _lint(_copy_tree(tmp_path), tmp_path)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
    assert "Contracts: 3 kept, 0 broken." in res.stdout, res.stdout


@pytest.mark.parametrize(("module", "planted", "broken"), [
    # an arrow back up a layer: the world imports the training loop
    ("ldvrl_bench/sim/path.py", "import ldvrl_bench.training.loop", "the toolkit's layers"),
    # the runtime reaching into the toolkit
    ("ldvrl_runtime/stats.py", "import ldvrl_bench.sim.reward", "the runtime imports no toolkit module"),
    # library code importing a command-line module (two layers' worth: the bench is below the cli)
    ("ldvrl_bench/bench/floor.py", "import ldvrl_runtime.cli", "nothing imports a command-line module"),
])
def test_a_planted_violation_breaks_its_contract(tmp_path, module, planted, broken):
    tree = _copy_tree(tmp_path)
    target = tree / module
    target.write_text(target.read_text() + f"\n{planted}  # planted\n")
    res = _lint(tree, tmp_path)
    assert res.returncode != 0, res.stdout[-3000:]
    assert f"{broken}" in res.stdout and "BROKEN" in res.stdout, res.stdout[-3000:]


def _cycles(graph: grimp.ImportGraph) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), i.e. every import circle."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    sys.setrecursionlimit(10_000)

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.find_modules_directly_imported_by(v):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for m in sorted(graph.modules):
        if m not in index:
            visit(m)
    return out


def test_no_module_is_part_of_an_import_circle():
    graph = grimp.build_graph("ldvrl_bench", "ldvrl_runtime")
    assert _cycles(graph) == []


def test_the_circle_finder_finds_a_circle():
    graph = grimp.ImportGraph()
    for a, b in (("p.a", "p.b"), ("p.b", "p.c"), ("p.c", "p.a"), ("p.c", "p.d")):
        graph.add_import(importer=a, imported=b)
    assert _cycles(graph) == [["p.a", "p.b", "p.c"]]


def _sources(*roots: Path) -> list[Path]:
    return sorted(p for r in roots for p in r.rglob("*.py") if "__pycache__" not in p.parts)


def test_our_modules_are_never_looked_up_with_importlib():
    found = []
    for f in _sources(*PACKAGES.values()):
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Call) and ast.unparse(node.func).endswith("import_module") and node.args and \
                    isinstance(node.args[0], ast.Constant) and str(node.args[0].value).startswith(tuple(PACKAGES)):
                found.append(f"{f.relative_to(ROOT)}:{node.lineno}")
    assert found == []


def _local_own_imports(f: Path) -> list[str]:
    """Imports of our own modules inside functions, outside ``if TYPE_CHECKING`` blocks."""
    hits = []

    def walk(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                continue
            if in_function and isinstance(child, ast.ImportFrom) and child.level == 0 and \
                    (child.module or "").startswith(tuple(PACKAGES)):
                hits.append(f"{f.relative_to(ROOT)}:{child.lineno} {child.module}")
            walk(child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)))

    walk(ast.parse(f.read_text(encoding="utf-8")), False)
    return hits


def test_below_the_command_line_our_modules_are_imported_at_the_top():
    library = [f for f in _sources(PACKAGES["ldvrl_bench"]) if "cli" not in f.relative_to(ROOT).parts]
    assert [h for f in library for h in _local_own_imports(f)] == []


def test_the_local_import_finder_finds_one(tmp_path):
    f = ROOT / "ldvrl_bench" / "_probe_for_the_test.py"
    try:
        f.write_text("def f():\n    from ldvrl_runtime.stats import bootstrap_ci\n    return bootstrap_ci\n")
        assert _local_own_imports(f) == ["ldvrl_bench/_probe_for_the_test.py:2 ldvrl_runtime.stats"]
    finally:
        f.unlink()


def test_every_runtime_library_module_is_under_the_no_cli_contract():
    """A new runtime module is covered the day it lands: the contract names the runtime's library modules."""
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    contracts = config["tool"]["importlinter"]["contracts"]
    (no_cli,) = [c for c in contracts if c["name"] == "nothing imports a command-line module"]
    runtime = PACKAGES["ldvrl_runtime"]
    commands = ("__init__", "cli", "cli_errors")
    library = {f"ldvrl_runtime.{p.stem}" for p in runtime.iterdir()
               if (p.suffix == ".py" or (p / "__init__.py").is_file()) and p.stem not in commands}
    assert library <= set(no_cli["source_modules"]), sorted(library - set(no_cli["source_modules"]))

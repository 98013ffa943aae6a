"""Every ``--help`` of both command lines is whole at 80 columns: each option name appears uncut, no line is
wider than the terminal, nothing is cut with an ellipsis; at 120 columns (Typer's Rich panels) the names are
whole too."""

from __future__ import annotations

import re

import pytest
import typer
from test_cli_errors_walk import _walk
from typer.testing import CliRunner

from ldvrl_bench.cli import app as bench_app
from ldvrl_runtime.cli import app as run_app

APPS = {"ldvrl-bench": bench_app, "ldvrl-run": run_app}


def _leaves() -> list[tuple[str, tuple[str, ...], object]]:
    out = []
    for prog, app in APPS.items():
        root = typer.main.get_command(app)
        for path in _walk(root, ()):
            cmd = root
            for name in path:
                cmd = cmd.commands[name]  # type: ignore[attr-defined]
            out.append((prog, path, cmd))
    return out


LEAVES = _leaves()


def _option_names(cmd: object) -> list[str]:
    return [o for p in cmd.params for o in (*p.opts, *getattr(p, "secondary_opts", ())) if o.startswith("-")]


@pytest.mark.parametrize("columns", [80, 120])
@pytest.mark.parametrize(("prog", "path", "cmd"), LEAVES, ids=[" ".join((p, *q)) for p, q, _ in LEAVES])
def test_help_shows_every_option_name_whole(prog: str, path: tuple[str, ...], cmd: object, columns: int):
    res = CliRunner(env={"COLUMNS": str(columns)}).invoke(APPS[prog], [*path, "--help"])
    assert res.exit_code == 0, res.output
    words = set(re.findall(r"--?[A-Za-z0-9][A-Za-z0-9-]*", res.output))
    missing = [o for o in _option_names(cmd) if o not in words]
    assert missing == [], f"{prog} {' '.join(path)} --help at {columns} columns cuts {missing}"
    assert "…" not in res.output
    assert max(len(line) for line in res.output.splitlines()) <= columns


def test_a_narrow_terminal_gets_the_plain_layout_and_a_wide_one_the_panels():
    narrow = CliRunner(env={"COLUMNS": "80"}).invoke(bench_app, ["evaluate", "--help"]).output
    wide = CliRunner(env={"COLUMNS": "120"}).invoke(bench_app, ["evaluate", "--help"]).output
    assert "╭" not in narrow and "Options:" in narrow
    assert "╭─ Detector" in wide

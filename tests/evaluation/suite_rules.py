"""The rule modules of ``ldvrl-bench suite choose|pool`` as their tests use them (tests/evaluation is on
sys.path for its tests)."""

import types
from importlib import import_module

import pytest

from ldvrl_bench.cli import app


def rules_with_main(module: str, command: str) -> types.SimpleNamespace:
    """``module``'s names, and ``main(argv)``: ``ldvrl-bench suite COMMAND ARGV`` as a user runs it (its exit
    code), so a test reads the rule and the command side by side."""
    rules = import_module(module)

    def main(argv):
        with pytest.raises(SystemExit) as done:
            app(["suite", command, *argv], prog_name="ldvrl-bench")
        return done.value.code

    return types.SimpleNamespace(**{k: getattr(rules, k) for k in dir(rules) if not k.startswith("__")}, main=main)

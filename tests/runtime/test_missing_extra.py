"""A command that imports an optional module which is not installed: one line naming the extra."""

from __future__ import annotations


def test_a_missing_extra_is_named_and_an_unknown_module_is_not_ours_to_explain(monkeypatch):
    import importlib.util

    from ldvrl_runtime import cli_errors

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None if name == "gymnasium" else real(name))
    torch_missing = ModuleNotFoundError("No module named 'torch'", name="torch")
    assert cli_errors.missing_extra_message(torch_missing) == (
        "this command needs torch, which is not installed: pip install 'ldvrl-bench[sim,train]'")
    assert cli_errors.missing_extra_message(ModuleNotFoundError("x", name="zmq.asyncio")) == (
        "this command needs zmq, which is not installed: pip install 'ldvrl-bench[zmq]'")
    monkeypatch.setattr(importlib.util, "find_spec", real)
    assert cli_errors.missing_extra_message(ModuleNotFoundError("x", name="gymnasium")) == (
        "this command needs gymnasium, which is not installed: pip install 'ldvrl-bench[sim]'")
    assert cli_errors.missing_extra_message(ModuleNotFoundError("x", name="ldvrl_bench.nope")) is None

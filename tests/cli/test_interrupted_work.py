"""SIGINT / SIGTERM on `evaluate` and `evaluate --suite`: the finished episodes are written, marked interrupted."""

from __future__ import annotations

import json
import os
import signal

import pytest
from typer.testing import CliRunner

from ldvrl_bench.cli import app
from ldvrl_bench.evaluation import evaluate as evaluate_module

runner = CliRunner()


def _lines(text):
    return [x for x in text.splitlines() if x.strip()]


def _signal_after(monkeypatch, n, signum):
    """The evaluation loop sends ``signum`` to this process after its n-th finished episode (a real signal)."""
    real = evaluate_module.run_episode
    count = {"n": 0}

    def run_episode(*args, **kwargs):
        rec = real(*args, **kwargs)
        count["n"] += 1
        if count["n"] > n:
            os.kill(os.getpid(), signum)
        return rec

    monkeypatch.setattr(evaluate_module, "run_episode", run_episode)


@pytest.mark.parametrize(("signum", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupted_evaluate_writes_its_finished_episodes(tmp_path, monkeypatch, signum, code):
    _signal_after(monkeypatch, 2, signum)  # the third episode's signal lands before its record is kept
    out = tmp_path / "eval.json"
    res = runner.invoke(app, ["evaluate", "--policy", "servo", "--env", "toy", "--episodes", "5", "--out", str(out),
                              "--no-progress"])
    name = signal.Signals(signum).name
    assert res.exit_code == code
    assert _lines(res.output) == [f"interrupted ({name}): 2 finished episode(s) written to {out} "
                                  "(interrupted: true)"]
    results = json.loads(out.read_text())["results"]
    assert results["interrupted"] is True and results["reason"] == name
    assert len(results["episodes"]) == 2 and results["pooled"]["episodes"] == 2
    assert not (tmp_path / ".eval.json.lock").exists()


def test_an_interrupted_suite_keeps_the_cell_in_flight_and_a_rerun_finishes_it(tmp_path, monkeypatch):
    _signal_after(monkeypatch, 1, signal.SIGTERM)
    out = tmp_path / "suite"
    argv = ["evaluate", "--suite", "smoke", "--condition", "as-trained", "--policy", "servo", "--env", "toy",
            "--episodes", "3", "--out", str(out)]
    res = runner.invoke(app, argv)
    assert res.exit_code == 143, res.output
    assert _lines(res.stderr)[-1] == (f"interrupted (SIGTERM): finished cells kept in {out / 'cells'}, the 1 finished "
                                      f"episode(s) of the cell in flight written to {out / 'interrupted.json'} "
                                      "(interrupted: true); rerun to resume")
    partial = json.loads((out / "interrupted.json").read_text())["results"]
    assert partial["interrupted"] is True and partial["reason"] == "SIGTERM"
    assert [e["condition"] for e in partial["episodes"]] == ["as-trained"]
    monkeypatch.undo()
    assert runner.invoke(app, argv).exit_code == 0
    assert not (out / "interrupted.json").exists() and len(list((out / "cells").iterdir())) == 1

"""`ldvrl-bench ship-agent`: a run goes to weights/ with its suite result, and `export` carries that result into
the ONNX sidecar only for the very model file it was measured on."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import torch
from cli_output import one_line_error
from typer.testing import CliRunner

from ldvrl_bench.agents.dqn import DQNAgent, DQNConfig
from ldvrl_bench.agents.networks import NetworkConfig
from ldvrl_bench.cli import app
from ldvrl_bench.models import export as ex
from ldvrl_bench.runs.config import RunConfig
from ldvrl_bench.runs.model_files import save_model
from ldvrl_runtime.detectors.model_files import sidecar_path
from ldvrl_runtime.fileio import write_json_atomic
from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.provenance import result_record

runner = CliRunner(env={"COLUMNS": "250"})
SPEC = FrameSpec(width=64, height=36, input_kind="depth")
NET = NetworkConfig(conv_layers=((4, 5, 4), (8, 3, 2)), fc_dims=(32, 16), head_hidden=(16,))


def _summary(successes: int, episodes: int) -> dict:
    rate = successes / episodes
    ci = [round(rate - 0.1, 2), min(1.0, round(rate + 0.1, 2))]
    return {"episodes": episodes, "success_rate": rate, "success_rate_ci95": ci,
            "mean_length": 40.0, "mean_length_ci95": [38.0, 42.0], "mean_return": 20.0,
            "mean_return_ci95": [18.0, 22.0], "collision_rate": 0.0, "collision_rate_ci95": [0.0, 0.0],
            "lost_rate": 1 - rate, "lost_rate_ci95": [0.0, 0.2], "outcomes": {"success": successes}}


def _run(tmp_path: Path) -> Path:
    run = tmp_path / "runs" / "dqn-x"
    run.mkdir(parents=True)
    torch.manual_seed(0)
    save_model(run / "model.pt", DQNAgent(DQNConfig(network=NET), SPEC), RunConfig(env="toy"), SPEC, episode=3)
    (run / "config.json").write_text(json.dumps({"kind": "train-dqn", "config": {"run": {"seed": 0}}}))
    (run / "summary.json").write_text(json.dumps({"results": {"complete": True, "episodes": 3}}))
    return run


def _suite(tmp_path: Path, label: str) -> Path:
    """A suite result by hand: the run and the servo in two conditions, 50 test episodes each."""
    cells = [{"policy": label, "condition": "as-trained", "summary": _summary(49, 50)},
             {"policy": label, "condition": "mirrored", "summary": _summary(47, 50)},
             {"policy": "servo", "condition": "as-trained", "summary": _summary(50, 50)},
             {"policy": "servo", "condition": "mirrored", "summary": _summary(48, 50)}]
    res = {"suite": "generalisation", "split": "test", "episodes": 50, "seeds": [200], "conditions": [],
           "policies": [label, "servo"], "env_overrides": {}, "cells": cells}
    out = tmp_path / "suite"
    out.mkdir()
    write_json_atomic(out / "suite.json", result_record("evaluate-suite", res, seed=200))
    return out


def test_ship_agent_keeps_the_suite_result_and_export_carries_it(tmp_path):
    run = _run(tmp_path)
    suite = _suite(tmp_path, str(run))
    wd = tmp_path / "weights"
    res = runner.invoke(app, ["ship-agent", "--run", str(run), "--name", "dqn-x", "--suite", str(suite),
                              "--weights-dir", str(wd)])
    assert res.exit_code == 0, res.output
    assert "2 conditions, lowest success 0.94 (mirrored)" in res.output
    pt = wd / "dqn-x.pt"
    assert pt.read_bytes() == (run / "model.pt").read_bytes()
    side = json.loads((wd / "dqn-x.json").read_text())
    assert side["model_sha256"] == hashlib.sha256(pt.read_bytes()).hexdigest()
    ev = side["evaluation"]
    assert (ev["suite"], ev["split"], ev["seeds"], ev["episodes"]) == ("generalisation", "test", [200], 50)
    assert ev["conditions"]["as-trained"]["success_rate"] == 0.98
    assert ev["conditions"]["mirrored"]["success_rate"] == 0.94
    assert ev["conditions"]["mirrored"]["success_rate_ci95"] == [0.84, 1.0]
    assert ev["conditions"]["mirrored"]["episodes"] == 50
    assert ev["baselines"] == {"servo": {"as-trained": 1.0, "mirrored": 0.96}}
    assert ev["source"]["sha256"] == hashlib.sha256((suite / "suite.json").read_bytes()).hexdigest()
    files = json.loads((wd / "manifest.json").read_text())["files"]
    assert files["dqn-x.pt"]["sha256"] == side["model_sha256"]
    assert files["dqn-x.json"]["sha256"] == hashlib.sha256((wd / "dqn-x.json").read_bytes()).hexdigest()

    onnx_res = ex.export_model(pt, wd / "dqn-x.onnx", n_states=5)
    assert onnx_res["evaluation"] == ev
    assert json.loads(sidecar_path(wd / "dqn-x.onnx").read_text())["results"]["evaluation"] == ev


def test_export_drops_a_suite_result_measured_on_other_bytes(tmp_path):
    run = _run(tmp_path)
    wd = tmp_path / "weights"
    res = runner.invoke(app, ["ship-agent", "--run", str(run), "--name", "dqn-x", "--suite",
                              str(_suite(tmp_path, str(run)) / "suite.json"), "--weights-dir", str(wd)])
    assert res.exit_code == 0, res.output
    torch.manual_seed(1)  # another model put in place of the shipped one: its sidecar no longer describes it
    save_model(wd / "dqn-x.pt", DQNAgent(DQNConfig(network=NET), SPEC), RunConfig(env="toy"), SPEC, episode=3)
    assert "evaluation" not in ex.export_model(wd / "dqn-x.pt", wd / "dqn-x.onnx", n_states=5)


def test_ship_agent_ships_a_snapshot_of_the_run_and_finds_it_in_the_suite_by_its_path(tmp_path):
    run = _run(tmp_path)
    snap = run / "snapshots" / "model-000002.pt"
    snap.parent.mkdir()
    torch.manual_seed(7)
    save_model(snap, DQNAgent(DQNConfig(network=NET), SPEC), RunConfig(env="toy"), SPEC, episode=2)
    wd = tmp_path / "weights"
    res = runner.invoke(app, ["ship-agent", "--run", str(run), "--model", str(snap), "--name", "dqn-x",
                              "--suite", str(_suite(tmp_path, str(snap))), "--weights-dir", str(wd)])
    assert res.exit_code == 0, res.output
    assert (wd / "dqn-x.pt").read_bytes() == snap.read_bytes() != (run / "model.pt").read_bytes()
    side = json.loads((wd / "dqn-x.json").read_text())
    # no machine path in shipped metadata: the run by its name, the snapshot inside it
    assert side["source_model"] == "dqn-x/snapshots/model-000002.pt" and side["evaluation"]["policy"] == str(snap)
    other = tmp_path / "elsewhere.pt"
    other.write_bytes(snap.read_bytes())
    line = one_line_error(runner.invoke(app, ["ship-agent", "--run", str(run), "--model", str(other), "--name",
                                              "dqn-y", "--weights-dir", str(wd)]))
    assert line == f"error: --model {other} is not a file of the run {run}"
    assert not (wd / "dqn-y.pt").exists()


def test_ship_agent_without_a_suite_records_no_evaluation(tmp_path):
    run = _run(tmp_path)
    wd = tmp_path / "weights"
    res = runner.invoke(app, ["ship-agent", "--run", str(run), "--name", "dqn-x", "--weights-dir", str(wd)])
    assert res.exit_code == 0, res.output
    side = json.loads((wd / "dqn-x.json").read_text())
    assert "evaluation" not in side and side["source_run"] == "dqn-x" and side["source_model"] == "dqn-x/model.pt"


def test_ship_agent_refuses_to_replace_without_force(tmp_path):
    run = _run(tmp_path)
    wd = tmp_path / "weights"
    wd.mkdir()
    (wd / "dqn-x.pt").write_bytes(b"the user's model")
    args = ["ship-agent", "--run", str(run), "--name", "dqn-x", "--weights-dir", str(wd)]
    assert one_line_error(runner.invoke(app, args)) == f"error: {wd / 'dqn-x.pt'} exists; pass --force to replace it"
    assert (wd / "dqn-x.pt").read_bytes() == b"the user's model"
    assert runner.invoke(app, [*args, "--force"]).exit_code == 0
    assert (wd / "dqn-x.pt").read_bytes() == (run / "model.pt").read_bytes()


@pytest.mark.parametrize("case", ["not-in-suite", "no-suite-json", "policy-without-suite", "not-a-run"])
def test_ship_agent_bad_inputs_are_one_line_and_write_nothing(tmp_path, case):
    run = _run(tmp_path)
    wd = tmp_path / "weights"
    args = ["ship-agent", "--run", str(run), "--name", "dqn-x", "--weights-dir", str(wd)]
    if case == "not-in-suite":
        suite = _suite(tmp_path, "runs/other")
        line = one_line_error(runner.invoke(app, [*args, "--suite", str(suite)]))
        assert line == (f"error: policy {str(run)!r} is not in {suite / 'suite.json'}: it holds "
                        f"['runs/other', 'servo']")
    elif case == "no-suite-json":
        (tmp_path / "empty").mkdir()
        line = one_line_error(runner.invoke(app, [*args, "--suite", str(tmp_path / "empty")]))
        assert line == (f"error: --suite {tmp_path / 'empty'} holds no suite.json (ldvrl-bench evaluate --suite "
                        f"NAME --out DIR)")
    elif case == "policy-without-suite":
        line = one_line_error(runner.invoke(app, [*args, "--policy", "runs/x"]))
        assert line == "error: --policy names the run in a --suite result; give --suite too"
    else:
        line = one_line_error(runner.invoke(app, ["ship-agent", "--run", str(tmp_path), "--weights-dir", str(wd)]))
        assert line == f"error: --run {tmp_path} is not a finished training run (needs model.pt and config.json)"
    assert not wd.exists()


def test_ship_agent_ships_an_ensemble_without_a_run_and_keeps_its_sources(tmp_path):
    """A `weights ensemble` belongs to no one run: --model alone ships it, NAME.json names every member by
    its sha256 (derived_from) and keeps the file's own configs, and the suite result goes with it."""
    from ldvrl_bench.models.derive import ensemble_models

    members = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        members.append(tmp_path / f"m{seed}.pt")
        save_model(members[-1], DQNAgent(DQNConfig(network=NET), SPEC), RunConfig(env="toy", seed=seed), SPEC,
                   episode=10 + seed)
    ens = tmp_path / "ens.pt"
    ensemble_models(members, ens, rule="vote")
    wd = tmp_path / "weights"
    res = runner.invoke(app, ["ship-agent", "--model", str(ens), "--name", "dqn-x", "--suite",
                              str(_suite(tmp_path, str(ens))), "--weights-dir", str(wd)])
    assert res.exit_code == 0, res.output
    assert (wd / "dqn-x.pt").read_bytes() == ens.read_bytes()
    side = json.loads((wd / "dqn-x.json").read_text())
    assert side["source_run"] is None and side["source_model"] == "ens.pt" and side["summary"] is None
    assert [m["sha256"] for m in side["derived_from"]["models"]] == [
        hashlib.sha256(m.read_bytes()).hexdigest() for m in members]
    assert [m["episode"] for m in side["derived_from"]["models"]] == [10, 11]
    cfg = side["config"]["config"]  # the layout of a run's config.json
    assert side["config"]["kind"] == "derived-model" and cfg["run"]["algo"] == "dqn"
    assert cfg["agent"]["ensemble_members"] == 2 and cfg["agent"]["ensemble_rule"] == "vote"
    assert cfg["run"]["seed"] == 0 and side["evaluation"]["conditions"]["mirrored"]["success_rate"] == 0.94
    assert ex.export_model(wd / "dqn-x.pt", wd / "dqn-x.onnx", n_states=5)["evaluation"] == side["evaluation"]


@pytest.mark.parametrize("case", ["neither", "plain-model"])
def test_ship_agent_without_a_run_needs_a_derived_model(tmp_path, case):
    wd = tmp_path / "weights"
    if case == "neither":
        line = one_line_error(runner.invoke(app, ["ship-agent", "--weights-dir", str(wd)]))
        assert line == "error: give --run RUN (a training run) or --model FILE (a model derived from several runs)"
    else:  # one run's snapshot, given without its run: its config.json and summary would be lost
        model = _run(tmp_path) / "model.pt"
        line = one_line_error(runner.invoke(app, ["ship-agent", "--model", str(model), "--weights-dir", str(wd)]))
        assert line == f"error: {model} is one training run's model, not a derived one: give its run too"
    assert not wd.exists()

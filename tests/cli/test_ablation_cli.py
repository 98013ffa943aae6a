"""`ldvrl-bench ablation plan|run|report` on toy-sized runs."""

import json

from cli_output import one_line_error
from typer.testing import CliRunner

from ldvrl_bench.cli import app

runner = CliRunner(env={"COLUMNS": "250"})
TOY = ["--env", "toy", "--env-set", "width=32", "--env-set", "height=32", "--env-set", "n_frames=2",
       "--env-set", "max_steps=15", "--set", "learning_starts=20", "--set", "buffer_size=200",
       "--set", "batch_size=4", "--set", "network.fc_dims=[16]"]


def test_plan_prints_every_run_and_its_train_command(tmp_path):
    res = runner.invoke(app, ["ablation", "plan", "--out", str(tmp_path / "abl")])
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert lines[0] == (f"# 20 runs x 250 episodes (exploration schedule of the 400-episode presets), seeds [0], "
                        f"into {tmp_path / 'abl'}")
    commands = [ln for ln in lines if ln.startswith("ldvrl-bench train ")]
    assert len(commands) == 20
    assert "# paper+loss-s0: added to paper: loss mse -> huber" in lines
    run_dir = tmp_path / "abl" / "paper+loss-s0"
    assert (f"ldvrl-bench train --algo dqn --preset paper --episodes 250 --seed 0 --out {run_dir} "
            "--set loss=huber --set exploration_fraction=0.8 --no-progress") in commands
    assert not (tmp_path / "abl").exists()  # plan writes nothing
    js = runner.invoke(app, ["ablation", "plan", "--episodes", "200", "--seeds", "0-2", "--json"])
    assert js.exit_code == 0, js.output
    d = json.loads(js.output)
    assert d["episodes"] == 200 and d["seeds"] == [0, 1, 2] and len(d["runs"]) == 60


def test_run_then_report_then_rerun_keeps_everything(tmp_path):
    out = tmp_path / "abl"
    res = runner.invoke(app, ["ablation", "run", "--out", str(out), "--episodes", "2", *TOY, "--only", "tuned"])
    assert res.exit_code == 0, res.output
    assert "ablation: 1 run visited (0 finished before)" in res.output
    assert (out / "tuned-s0" / "summary.json").is_file() and not (out / "paper-s0").exists()
    # no plan options: the plan recorded in --out is continued
    again = runner.invoke(app, ["ablation", "run", "--out", str(out), "--only", "tuned-s0"])
    assert again.exit_code == 0, again.output
    assert "ablation: 1 run visited (1 finished before)" in again.output
    rep = runner.invoke(app, ["ablation", "report", str(out), "--conditions", "as-trained", "--episodes", "2",
                              "--n-boot", "200"])
    assert rep.exit_code == 0, rep.output
    assert "| tuned | the tuned preset | 0 |" in rep.output
    assert sorted(p.name for p in (out / "report").iterdir()) == ["ablation.csv", "ablation.json", "ablation.md",
                                                                 "ablation.png", "cells"]


def test_bad_values_are_one_line_errors(tmp_path):
    out = tmp_path / "abl"
    assert runner.invoke(app, ["ablation", "run", "--out", str(out), "--episodes", "2", *TOY,
                               "--only", "paper"]).exit_code == 0
    other = runner.invoke(app, ["ablation", "run", "--out", str(out), "--episodes", "3", *TOY])
    assert one_line_error(other).startswith(f"error: {out} holds another ablation ({out / 'plan.json'}: --episodes 2")
    only = runner.invoke(app, ["ablation", "run", "--out", str(out), "--only", "tuned-s7"])
    assert one_line_error(only).startswith("error: --only 'tuned-s7' is not a run of this plan: choose one of "
                                           "['paper-s0', 'tuned-s0',")
    varied = runner.invoke(app, ["ablation", "plan", "--set", "loss=mse"])
    assert one_line_error(varied).startswith("error: --set loss: the ablation sets it itself")
    seeds = runner.invoke(app, ["ablation", "plan", "--seeds", "3-1"])
    assert one_line_error(seeds) == "error: --seeds range '3-1' is reversed: write it low-high, e.g. 1-3"
    (tmp_path / "mine.txt").write_text("mine")
    as_file = runner.invoke(app, ["ablation", "run", "--out", str(tmp_path / "mine.txt")])
    assert one_line_error(as_file) == f"error: --out {tmp_path / 'mine.txt'} is a file: it names the ablation's folder"
    assert (tmp_path / "mine.txt").read_text() == "mine"
    missing = runner.invoke(app, ["ablation", "report", str(tmp_path / "nothing")])
    assert one_line_error(missing) == (f"error: {tmp_path / 'nothing'} is not a folder: give the ablation's --out "
                                       "folder")
    cond = runner.invoke(app, ["ablation", "report", str(out), "--conditions", "as-trained,upside-down"])
    assert one_line_error(cond).startswith("error: unknown condition(s) ['upside-down']: choose from ['as-trained',")
    episodes = runner.invoke(app, ["ablation", "plan", "--episodes", "0"])
    assert one_line_error(episodes).startswith("error: Invalid value for '--episodes'")

"""The single-factor ablation (``agents/ablation.py``): its plan by hand, running it resumably and its report,
on toy-sized runs (the real budget is 20 runs x 250 episodes)."""

import csv
import json
from pathlib import Path

import pytest

from ldvrl_bench.agents.dqn import DQNConfig, linear_epsilon
from ldvrl_bench.runs.config import apply_agent_overrides, parse_assignments
from ldvrl_bench.training import ablation

#: toy-sized runs: the tiny toy world, a small replay and network (fields the ablation does not vary)
TOY_ENV_SET = ("width=32", "height=32", "n_frames=2", "max_steps=20", "success_steps=15")
TOY_SET = ("learning_starts=30", "buffer_size=300", "batch_size=8", "network.fc_dims=[16]")


def toy_plan(out: Path, episodes: int = 2) -> ablation.Plan:
    return ablation.make_plan(out, episodes=episodes, env="toy", env_set=TOY_ENV_SET, agent_set=TOY_SET)


def config_of(run: ablation.PlannedRun) -> DQNConfig:
    """The agent config ``ldvrl-bench train`` builds from the run's arguments (--preset and every --set)."""
    argv = list(run.argv)
    sets = [argv[i + 1] for i, a in enumerate(argv) if a == "--set"]
    return apply_agent_overrides(DQNConfig.preset_named(argv[argv.index("--preset") + 1]),
                                 parse_assignments(sets, "--set"))


def test_the_changes_are_the_presets_differences():
    assert ablation.preset_changes() == [
        ("learning_rate", 0.005, 0.00025), ("double_dqn", False, True), ("loss", "mse", "huber"),
        ("max_grad_norm", None, 10.0), ("target_update_interval", 1000, 500), ("exploration_fraction", 0.5, 0.3),
        ("network.head_hidden", (), (256,)), ("precision", "fp32", "bf16")]


def test_the_plan_lists_every_variant_once_per_seed():
    plan = ablation.make_plan(Path("runs/abl"), seeds=[0, 1])
    names = [v.name for v in ablation.variants()]
    # 2 presets + 8 changes added to paper + 8 removed from tuned + 2 new options
    assert len(names) == 20 and len(set(names)) == 20
    assert names[:4] == ["paper", "tuned", "paper+learning_rate", "paper+double_dqn"]
    assert names[-2:] == ["tuned+n_step", "tuned+dueling"]
    assert [r.name for r in plan.runs][:3] == ["paper-s0", "paper-s1", "tuned-s0"]
    run = next(r for r in plan.runs if r.name == "tuned-loss-s1")
    assert run.argv == ("train", "--algo", "dqn", "--preset", "tuned", "--episodes", "250", "--seed", "1",
                        "--out", str(Path("runs/abl/tuned-loss-s1")), "--set", "loss=mse",
                        "--set", "exploration_fraction=0.48", "--no-progress")
    assert run.command.startswith("ldvrl-bench train --algo dqn --preset tuned --episodes 250 --seed 1")


def test_each_variant_differs_from_its_preset_in_exactly_its_own_field():
    plan = ablation.make_plan(Path("runs/abl"), episodes=400)  # at 400 the schedule needs no scaling
    paper, tuned = DQNConfig.paper().to_dict(), DQNConfig.tuned().to_dict()
    for run in plan.runs:
        got = config_of(run).to_dict()
        base = paper if run.variant.preset == "paper" else tuned
        flat = {**{k: v for k, v in got.items() if k != "network"},
                **{f"network.{k}": v for k, v in got["network"].items()}}
        flat_base = {**{k: v for k, v in base.items() if k != "network"},
                     **{f"network.{k}": v for k, v in base["network"].items()}}
        differs = sorted(k for k in flat if flat[k] != flat_base[k])
        want = sorted(run.variant.overrides)
        assert differs == want, run.name
    # the one-field variants at each end: paper + the tuned lr, tuned with the paper's head
    by = {r.variant.name: config_of(r) for r in plan.runs}
    assert by["paper+learning_rate"] == DQNConfig.paper(learning_rate=2.5e-4)
    assert by["tuned-head_hidden"].network.head_hidden == () and by["tuned-head_hidden"].double_dqn
    assert by["tuned+n_step"] == DQNConfig.tuned(n_step=3)


def test_a_shorter_budget_keeps_the_400_episode_exploration_schedule():
    plan = ablation.make_plan(Path("runs/abl"), episodes=250)
    by = {r.variant.name: config_of(r) for r in plan.runs}
    # tuned: 0.3 of 400 = episode 120 = 0.48 of 250; paper: 0.5 of 400 = 200 = 0.8 of 250
    assert by["tuned"].exploration_fraction == 0.48 and by["paper"].exploration_fraction == 0.8
    assert by["paper+exploration_fraction"].exploration_fraction == 0.48
    assert by["tuned-exploration_fraction"].exploration_fraction == 0.8
    # epsilon by episode, 250-episode run vs the 400-episode preset: 1.0 -> 0.05 over 120 episodes
    # episode 60: 1 + (60 / 120) * (0.05 - 1) = 0.525; from 120 on: 0.05
    for ep, eps in [(0, 1.0), (60, 0.525), (119, 1 + 119 / 120 * -0.95), (120, 0.05), (249, 0.05)]:
        assert linear_epsilon(by["tuned"], ep, 250) == pytest.approx(eps, abs=1e-12)
        assert linear_epsilon(DQNConfig.tuned(), ep, 400) == pytest.approx(eps, abs=1e-12)
    # paper, episode 100: 1 + (100 / 200) * -0.95 = 0.525
    assert linear_epsilon(by["paper"], 100, 250) == pytest.approx(0.525, abs=1e-12)
    # below 200 episodes the paper's 200-episode decay cannot fit: the fraction is capped at 1
    assert ablation.scaled_exploration_fraction(0.5, 100) == 1.0
    assert ablation.scaled_exploration_fraction(0.3, 200) == pytest.approx(0.6)


def test_the_plan_refuses_what_it_varies_and_bad_budgets():
    with pytest.raises(ValueError, match=r"^--set learning_rate: the ablation sets it itself; the fields it varies"):
        ablation.make_plan(Path("x"), agent_set=["learning_rate=0.1"])
    with pytest.raises(ValueError, match=r"^--set exploration_fraction, loss: the ablation sets them itself"):
        ablation.make_plan(Path("x"), agent_set=["loss=mse", "exploration_fraction=0.2"])
    with pytest.raises(ValueError, match=r"^--episodes must be an integer >= 1, got 0$"):
        ablation.make_plan(Path("x"), episodes=0)
    with pytest.raises(ValueError, match=r"DQNConfig\.batch_size"):  # checked at planning, not mid-ablation
        ablation.make_plan(Path("x"), agent_set=["batch_size=0"])


def _rows(run_dir: Path) -> list[dict[str, str]]:
    from ldvrl_bench.runs.rundir import TIME_FIELDS

    with open(run_dir / "episodes.csv", newline="") as fh:
        return [{k: v for k, v in r.items() if k not in TIME_FIELDS} for r in csv.DictReader(fh)]


def _train_cli(argv: list[str]) -> None:
    """A planned run's command, through the real command line (the plan's argv is what a user reruns)."""
    from ldvrl_bench.cli import app

    app(list(argv), prog_name="ldvrl-bench", standalone_mode=False)


def test_run_skips_finished_runs_and_resumes_an_interrupted_one(tmp_path):
    out = tmp_path / "abl"
    plan = toy_plan(out)
    first = ablation.run_plan(plan, only=["paper-s0", "tuned-s0"], log=False)
    assert [(v["name"], v["state"]) for v in first] == [("paper-s0", "new"), ("tuned-s0", "new")]
    assert json.loads((out / "plan.json").read_text())["config"]["episodes"] == 2
    stamp = (out / "paper-s0" / "model.pt").stat().st_mtime_ns
    # an interrupted run: tuned+n_step trained 1 of its 2 episodes, killed after its checkpoint (no summary)
    n_step = plan.run_named("tuned+n_step-s0")
    argv = list(n_step.argv)
    argv[argv.index("--episodes") + 1] = "1"
    _train_cli(argv)
    (n_step.out / "summary.json").unlink()
    # a run killed before its first checkpoint: nothing to resume from
    dueling = plan.run_named("tuned+dueling-s0")
    dueling.out.mkdir()
    (dueling.out / "config.json").write_text("{}")
    again = ablation.run_plan(plan, only=["paper-s0", "tuned+n_step-s0", "tuned+dueling-s0"], log=False)
    assert [v["state"] for v in again] == ["done", "resume", "restart"]
    assert (out / "paper-s0" / "model.pt").stat().st_mtime_ns == stamp  # not retrained
    assert (out / "tuned+dueling-s0.incomplete-1" / "config.json").read_text() == "{}"  # moved aside, kept
    for r in (n_step, dueling):
        assert ablation.run_state(r, 2) == "done"
    # the resumed run equals one trained without the interruption
    _train_cli([a if a != str(n_step.out) else str(tmp_path / "whole") for a in n_step.argv])
    assert _rows(n_step.out) == _rows(tmp_path / "whole") and len(_rows(n_step.out)) == 2


def test_a_folder_holds_one_ablation(tmp_path):
    out = tmp_path / "abl"
    ablation.run_plan(toy_plan(out), only=["paper-s0"], log=False)
    with pytest.raises(ValueError, match=r"holds another ablation \(.*plan\.json: --episodes 2, --seeds \[0\], "
                                         r"--env toy\): rerun it with the same options"):
        ablation.run_plan(toy_plan(out, episodes=3), log=False)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("x")
    with pytest.raises(ValueError, match=r"is a non-empty folder that holds no ablation \(plan\.json\)"):
        ablation.run_plan(toy_plan(tmp_path / "mine"), log=False)
    assert sorted(p.name for p in (tmp_path / "mine").iterdir()) == ["notes.txt"]
    with pytest.raises(ValueError, match=r"^--only 'tuned-s9' is not a run of this plan: choose one of \['paper-s0'"):
        ablation.run_plan(toy_plan(out), only=["tuned-s9"], log=False)
    # the recorded plan is rebuilt as it was made
    assert ablation.read_plan(out).key() == toy_plan(out).key()


def test_report_pools_each_variants_validation_episodes(tmp_path):
    out = tmp_path / "abl"
    ablation.run_plan(toy_plan(out), only=["paper-s0", "tuned-s0"], log=False)
    res = ablation.report(out, conditions=["as-trained"], episodes=3, n_boot=200, log=False)
    assert [r["variant"] for r in res["variants"]] == ["paper", "tuned"]
    assert len(res["unfinished"]) == 18 and "tuned+dueling-s0" in res["unfinished"]
    cell = res["variants"][1]["conditions"]["as-trained"]
    assert cell["episodes"] == 3 and 0.0 <= cell["success_rate_ci95"][0] <= cell["success_rate"]
    # the validation seeds: evaluation seed 100, episode i -> env seed 2 (100 * 1000003 + i) + 1
    cells = sorted((out / "report" / "cells").glob("tuned-s0-*/cells/*.json"))
    assert len(cells) == 1
    seeds = [e["env_seed"] for e in json.loads(cells[0].read_text())["cell"]["episodes"]]
    assert seeds == [200000601, 200000603, 200000605]
    md = (out / "report" / "ablation.md").read_text()
    assert "| tuned | the tuned preset | 0 |" in md and "Not finished yet" in md
    with open(out / "report" / "ablation.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["variant"], r["condition"], r["episodes"]) for r in rows] == [("paper", "as-trained", "3"),
                                                                             ("tuned", "as-trained", "3")]
    assert (out / "report" / "ablation.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "report" / "ablation.json").read_text())["kind"] == "ablation-report"
    # a rerun flies nothing again: the cells are kept (same model files)
    stamp = cells[0].stat().st_mtime_ns
    ablation.report(out, conditions=["as-trained"], episodes=3, n_boot=200, log=False)
    assert cells[0].stat().st_mtime_ns == stamp


def test_report_refuses_a_folder_without_finished_runs(tmp_path):
    with pytest.raises(ValueError, match=r"is not an ablation folder: it has no plan\.json"):
        ablation.report(tmp_path)
    out = tmp_path / "abl"
    plan = toy_plan(out)
    ablation.check_out(out, plan)
    out.mkdir()
    from ldvrl_runtime.fileio import write_json_atomic
    from ldvrl_runtime.provenance import result_record

    write_json_atomic(out / "plan.json", result_record("ablation-plan", {}, config=plan.to_dict()))
    with pytest.raises(ValueError, match=r"has no finished run yet \(20 planned\): run `ldvrl-bench ablation run"):
        ablation.report(out)
    ablation.run_plan(plan, only=["paper-s0"], log=False)
    with pytest.raises(ValueError, match=r"^unknown condition\(s\) \['as-traned'\]: choose from \['as-trained'"):
        ablation.report(out, conditions=["as-traned"], episodes=1, n_boot=100, log=False)

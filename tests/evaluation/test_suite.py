"""The generalisation suite: every condition builds and flies, seed sets are disjoint, tables are exact,
``evaluate --suite`` and ``evaluate --env-set`` through the CLI."""

import csv
import io
import json

import numpy as np
import pytest
from cli_output import one_line_error
from typer.testing import CliRunner

from ldvrl_bench.cli import app
from ldvrl_bench.evaluation.evaluate import baseline_source, model_source
from ldvrl_bench.evaluation.pooling import pool_seeds
from ldvrl_bench.evaluation.suite import (
    CONDITIONS,
    SEED_SETS,
    SELECTION_SEEDS,
    SUITES,
    VALIDATION_SPLITS,
    suite_conditions,
    suite_csv,
    suite_env_seeds,
    suite_markdown,
)
from ldvrl_bench.runs.config import apply_env_overrides
from ldvrl_bench.sim import EnvConfig
from ldvrl_runtime.paths import shipped_file
from ldvrl_runtime.seeds import eval_env_seeds

runner = CliRunner(env={"COLUMNS": "250"})
REQUIRED = {"as-trained", "new-worlds", "mirrored", "speed-1.0", "speed-2.0", "speed-2.5", "speed-change",
            "obstacles-x2", "near-path", "on-path", "stereo-depth", "box-noise", "frame-drop", "action-latency"}



def test_the_suite_has_every_condition_the_issue_names():
    assert REQUIRED <= set(CONDITIONS)
    assert set(SUITES["generalisation"][0]) == set(CONDITIONS) and SUITES["generalisation"][1] >= 50
    assert CONDITIONS["as-trained"].env_overrides == {} and CONDITIONS["as-trained"].wrappers == ()
    with pytest.raises(ValueError, match="unknown suite 'full'.*generalisation"):
        suite_conditions("full")


@pytest.mark.parametrize("name", sorted(CONDITIONS))
def test_each_condition_builds_and_runs_one_step(name):
    cond = CONDITIONS[name]
    kwargs = apply_env_overrides("uav", {}, cond.env_overrides)
    env, pol = baseline_source("servo", "uav", kwargs, "depth", 0, cond.wrappers)
    try:
        cfg = env.unwrapped.config
        for k, v in cond.env_overrides.items():
            assert getattr(cfg, k) == v
        obs, _ = env.reset(seed=suite_env_seeds("test", 1)[0])
        obs, r, term, trunc, info = env.step(pol(obs))
        assert info["step"] == 1 and -1.0 <= r <= 1.0
    finally:
        env.close()


def test_seed_sets_are_disjoint_from_training_selection_and_each_other():
    n = 5_000
    test, val = set(suite_env_seeds("test", n)), set(suite_env_seeds("validation", n))
    val2, val3 = set(suite_env_seeds("validation2", n)), set(suite_env_seeds("validation3", n))
    val4, test2 = set(suite_env_seeds("validation4", n)), set(suite_env_seeds("test2", n))
    selection = set(eval_env_seeds(SELECTION_SEEDS, n))
    assert len(test) == len(val) == len(val2) == len(val3) == len(val4) == len(test2) == n
    assert not test & val and not test & selection and not val & selection
    assert not val2 & (test | val | selection) and not val3 & (test | val | val2 | selection)
    assert not val4 & (test | val | val2 | val3 | selection)
    assert not test2 & (test | val | val2 | val3 | val4 | selection)
    assert all(s % 2 == 1 for s in test | val | val2 | val3 | val4 | test2)  # training env seeds are all even
    fresh = [set(suite_env_seeds(name, n)) for name in ("test3", "test4", "test5", "test6", "validation5", "test7",
                                                                 "validation6", "test8")]
    earlier = test | val | val2 | val3 | val4 | test2 | selection
    for k, split in enumerate(fresh):
        assert len(split) == n and not split & earlier and all(s % 2 == 1 for s in split)
        assert not any(split & other for other in fresh[k + 1:])
    assert suite_env_seeds("test3", 1) == [1_400_004_201]  # by hand: 2 * 700 * 1_000_003 + 1
    assert SEED_SETS == {"validation": (100,), "test": (200,), "validation2": (300,), "validation3": (400,),
                         "validation4": (500,), "test2": (600,), "test3": (700,), "test4": (800,), "test5": (900,),
                         "test6": (1000,), "validation5": (1100,), "test7": (1200,), "validation6": (1300,),
                         "test8": (1400,)}
    # never a test set
    assert VALIDATION_SPLITS == ("validation", "validation2", "validation3", "validation4", "validation5",
                                 "validation6")
    assert suite_env_seeds("test7", 1) == [2_400_007_201]  # by hand: 2 * 1200 * 1_000_003 + 1
    assert suite_env_seeds("test8", 2) == [2_800_008_401, 2_800_008_403]  # 2 * 1400 * 1_000_003 + 1, + 2
    # by hand: eval_env_seed(200, 0) = 2 * 200 * 1_000_003 + 1, and 2 * 300 * 1_000_003 + 1
    assert suite_env_seeds("test", 2) == [400_001_201, 400_001_203]
    assert suite_env_seeds("validation2", 1) == [600_001_801]
    assert suite_env_seeds("validation3", 2) == [800_002_401, 800_002_403]
    assert suite_env_seeds("validation4", 1) == [1_000_003_001]  # 2 * 500 * 1_000_003 + 1
    assert suite_env_seeds("test2", 2) == [1_200_003_601, 1_200_003_603]  # 2 * 600 * 1_000_003 + 1, + 2
    with pytest.raises(ValueError, match="unknown seed set 'train'"):
        suite_env_seeds("train", 1)


def test_env_overrides_are_type_checked_by_name():
    assert apply_env_overrides("uav", {"n_obstacles": 10}, {"target_speed_mps": 2})["target_speed_mps"] == 2.0
    with pytest.raises(ValueError, match="EnvConfig.n_obstacles must be an integer, got .many."):
        apply_env_overrides("uav", {}, {"n_obstacles": "many"})
    with pytest.raises(ValueError, match="unknown field 'speed'.*target_speed_mps"):
        apply_env_overrides("uav", {}, {"speed": 2.0})
    out = apply_env_overrides("uav", {}, {"reward.variant": "paper-normalised"})
    assert EnvConfig.from_dict(out).reward.variant == "paper-normalised"
    with pytest.raises(ValueError, match="mirror_path"):  # the whole config's own checks run too
        apply_env_overrides("uav", {}, {"mirror_path": "sometimes"})


def test_env_overrides_apply_on_top_of_a_runs_own_config():
    model = shipped_file("dqn-depth-stack.pt")
    rec = json.loads(model.with_suffix(".json").read_text())
    env, _ = model_source(model, {"target_speed_mps": 2.5, "n_obstacles": 3}, (("action_latency", {}),))
    try:
        cfg = env.unwrapped.config
        assert cfg.target_speed_mps == 2.5 and cfg.n_obstacles == 3
        recorded = rec.get("env_config") or EnvConfig().to_dict()
        assert cfg.max_steps == recorded.get("max_steps", 100)
        assert type(env).__name__ == "ActionLatency"
    finally:
        env.close()


def test_every_condition_starts_from_the_reference_world_whatever_the_run_trained_in(monkeypatch):
    """A domain-randomised run's recorded env (new worlds, both paths, 1.75 +- 43% m/s) must not leak into the
    conditions: as-trained is world 0 / 8L / 1.5 m/s fixed for every policy, and mirrored changes the path only."""
    import ldvrl_bench.evaluation.suite as suite_module
    from ldvrl_bench.evaluation.suite import REFERENCE_ENV, run_suite

    # EnvConfig's defaults, written out by hand (docs/generalisation.md, "Conditions")
    assert REFERENCE_ENV == {"world_seed": 0, "mirror_path": "never", "target_speed_mps": 1.5, "speed_jitter": 0.0,
                             "speed_change_step": 0, "speed_change_factor": 1.0, "n_obstacles": 40,
                             "obstacle_jitter": 0.0, "obstacle_clearance_m": 3.0, "path_overhangs": 0}
    calls: list[dict] = []

    def fake_evaluate(runs, policy, *, env_overrides=None, env_kwargs=None, **kw):
        calls.append(env_overrides if runs else env_kwargs)
        pooled = {"success_rate": 1.0, "success_rate_ci95": [1.0, 1.0]}
        return {"pooled": pooled, "episodes": []}

    monkeypatch.setattr(suite_module, "evaluate", fake_evaluate)  # the name the suite calls
    # the shipped model stands in for any tracking-env run: its recorded env never reaches the conditions
    run_suite("generalisation", runs=[str(shipped_file("dqn-depth-stack.pt"))], policies=["servo"], episodes=1,
              log=False, env_overrides={"n_obstacles": 30}, conditions=["as-trained", "mirrored", "speed-1.0"])
    calls = calls[:4]
    as_trained, mirrored, slow, servo_as_trained = calls  # the run's three cells, then the servo's first
    assert as_trained == {**REFERENCE_ENV, "n_obstacles": 30}  # --env-set goes over the reference world
    assert mirrored == {**REFERENCE_ENV, "n_obstacles": 30, "mirror_path": "always"}
    assert slow["target_speed_mps"] == 1.0 and slow["speed_jitter"] == 0.0 and slow["world_seed"] == 0
    assert servo_as_trained == as_trained  # runs and baselines fly the same world


def test_condition_picks_suite_cells_and_unknown_ones_are_refused(tmp_path):
    res = runner.invoke(app, ["evaluate", "--suite", "smoke", "--policy", "servo", "--episodes", "1",
                              "--n-boot", "100", "--condition", "as-trained", "--out", str(tmp_path / "s")])
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader((tmp_path / "s" / "suite.csv").open()))
    assert [r["condition"] for r in rows] == ["as-trained"]
    msg = one_line_error(runner.invoke(app, ["evaluate", "--suite", "smoke", "--policy", "servo",
                                             "--condition", "fast"]))
    assert msg.startswith("error: --condition 'fast' is no suite condition; choose from as-trained, new-worlds")
    msg = one_line_error(runner.invoke(app, ["evaluate", "--policy", "servo", "--condition", "as-trained"]))
    assert msg == "error: --condition only applies with --suite"


def _fake_result():
    def summary(succ, lo, hi):
        s = {"episodes": 4, "outcomes": {}}
        for m in ("success_rate", "mean_length", "mean_return", "collision_rate", "lost_rate"):
            s[m], s[f"{m}_ci95"] = 0.0, [0.0, 0.0]
        s["success_rate"], s["success_rate_ci95"] = succ, [lo, hi]
        return s

    return {"suite": "smoke", "split": "test", "seeds": [200], "episodes": 4, "policies": ["servo", "random"],
            "conditions": [{"name": "as-trained"}, {"name": "box-noise"}],
            "cells": [{"policy": "servo", "condition": "as-trained", "summary": summary(1.0, 1.0, 1.0)},
                      {"policy": "servo", "condition": "box-noise", "summary": summary(0.75, 0.25, 1.0)},
                      {"policy": "random", "condition": "as-trained", "summary": summary(0.0, 0.0, 0.0)}]}


def test_markdown_and_csv_tables_are_exact():
    md = suite_markdown(_fake_result())
    assert "| as-trained | 1.00 [1.00, 1.00] | 0.00 [0.00, 0.00] |" in md
    assert "| box-noise | 0.75 [0.25, 1.00] | - |" in md  # a missing cell is a dash, not a crash
    rows = list(csv.DictReader(io.StringIO(suite_csv(_fake_result()))))
    assert len(rows) == 3 and rows[1]["condition"] == "box-noise"
    assert (rows[1]["success_rate"], rows[1]["success_rate_ci_lo"], rows[1]["success_rate_ci_hi"]) == \
        ("0.7500", "0.2500", "1.0000")


def _episodes(outcomes: str) -> list[dict]:
    """Episode records from a string of outcomes: s(uccess), c(ollision), l(ost)."""
    names = {"s": "success", "c": "collision", "l": "lost"}
    return [{"length": 50 if o == "s" else 10, "return": 1.0, "success": o == "s", "collision": o == "c",
             "lost": o == "l", "outcome": names[o]} for o in outcomes]


def test_seeds_of_one_setting_are_pooled_per_condition():
    cells = [{"policy": "runs/a-s0", "condition": "as-trained", "episodes": _episodes("ssss"),
              "summary": {"success_rate": 1.0}},
             {"policy": "runs/a-s1", "condition": "as-trained", "episodes": _episodes("sslc"),
              "summary": {"success_rate": 0.5}},
             {"policy": "runs/a-s0", "condition": "mirrored", "episodes": _episodes("ssss"),
              "summary": {"success_rate": 1.0}},  # a-s1 not flown mirrored: no pooled mirrored row
             {"policy": "runs/b-s0", "condition": "as-trained", "episodes": _episodes("llll"),
              "summary": {"success_rate": 0.0}}]
    stack = "DQN (tuned, stack, depth)"
    settings = {"runs/a-s0": ("key-a", stack), "runs/a-s1": ("key-a", stack),
                "runs/b-s0": ("key-b", "DQN (tuned, lstm, depth)")}  # b has one seed: nothing to pool
    rows = pool_seeds(cells, settings, n_boot=200)
    assert len(rows) == 1
    row = rows[0]
    assert (row["setting"], row["runs"], row["condition"]) == ("DQN (tuned, stack, depth)", ["runs/a-s0", "runs/a-s1"],
                                                              "as-trained")
    assert row["per_run_success"] == [1.0, 0.5]
    s = row["summary"]
    assert s["episodes"] == 8 and s["success_rate"] == 0.75 and s["outcomes"] == {"success": 6, "lost": 1,
                                                                                  "collision": 1}
    # two settings with one label (e.g. default env vs domain-random) keep apart by a hash of their key
    twin = {**settings, "runs/b-s0": ("key-b", "DQN (tuned, stack, depth)"),
            "runs/b-s1": ("key-b", "DQN (tuned, stack, depth)")}
    cells_b = [*cells, {"policy": "runs/b-s1", "condition": "as-trained", "episodes": _episodes("ssss"),
                        "summary": {"success_rate": 1.0}}]
    labels = [r["setting"] for r in pool_seeds(cells_b, twin, n_boot=200)]
    assert len(labels) == 2 and len(set(labels)) == 2 and all(la.startswith("DQN (tuned, stack, depth) #")
                                                             for la in labels)
    res = {**_fake_result(), "pooled": rows}
    md = suite_markdown(res)
    assert "| as-trained | 0.75 [" in md and "(1.00, 0.50) |" in md and "DQN (tuned, stack, depth) (2 runs)" in md
    assert "| box-noise | - |" in md
    csv_rows = list(csv.DictReader(io.StringIO(suite_csv(res))))
    assert csv_rows[-1]["policy"] == "seeds pooled: DQN (tuned, stack, depth)" and csv_rows[-1]["episodes"] == "8"


def test_suite_through_the_cli_writes_tables_and_resumes(tmp_path):
    out = tmp_path / "suite"
    args = ["evaluate", "--suite", "smoke", "--policy", "servo", "--episodes", "1", "--n-boot", "100",
            "--out", str(out)]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    for name in ("suite.md", "suite.csv", "suite.png", "suite.json"):
        assert (out / name).is_file()
    rows = list(csv.DictReader((out / "suite.csv").open()))
    assert [r["condition"] for r in rows] == list(SUITES["smoke"][0]) and all(r["episodes"] == "1" for r in rows)
    rec = json.loads((out / "suite.json").read_text())
    assert rec["config"]["split"] == "test" and rec["config"]["seeds"] == [200]
    assert [e["env_seed"] for e in rec["results"]["cells"][0]["episodes"]] == suite_env_seeds("test", 1)
    again = runner.invoke(app, args)
    assert again.exit_code == 0 and again.output.count("done before, kept") == len(rows)
    assert np.array_equal(np.frombuffer((out / "suite.png").read_bytes()[:8], np.uint8),
                          np.frombuffer(b"\x89PNG\r\n\x1a\n", np.uint8))


def test_suite_cli_refuses_bad_requests_in_one_line(tmp_path):
    msg = one_line_error(runner.invoke(app, ["evaluate", "--suite", "nope", "--policy", "servo"]))
    assert "unknown suite 'nope'" in msg
    msg = one_line_error(runner.invoke(app, ["evaluate", "--suite", "smoke", "--policy", "servo", "--seeds", "3"]))
    assert "--seeds does not apply with --suite" in msg
    msg = one_line_error(runner.invoke(app, ["evaluate", "--suite", "smoke", "--policy", "servo",
                                             "--split", "train"]))
    assert "--split must be one of" in msg
    (tmp_path / "mine.txt").write_text("keep me")
    msg = one_line_error(runner.invoke(app, ["evaluate", "--suite", "smoke", "--policy", "servo",
                                             "--out", str(tmp_path)]))
    assert "non-empty folder" in msg and (tmp_path / "mine.txt").read_text() == "keep me"


def test_env_set_on_a_run_through_the_cli():
    model = str(shipped_file("dqn-depth-stack.pt"))
    res = runner.invoke(app, ["evaluate", "--run", model, "--episodes", "1", "--n-boot", "100", "--no-progress",
                              "--env-set", "n_obstacles=0", "--env-set", "target_speed_mps=2.0", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output[res.output.index("{"):])
    assert out["config"]["env_overrides"] == {"n_obstacles": 0, "target_speed_mps": 2.0}
    msg = one_line_error(runner.invoke(app, ["evaluate", "--run", model, "--env-set", "n_obstacles=lots"]))
    assert "EnvConfig.n_obstacles" in msg and "lots" in msg


def test_a_conditions_own_setting_wins_over_a_colliding_env_set(monkeypatch):
    """``--env-set n_obstacles=30`` sits under every condition's own overrides: obstacles-x2 still flies 80, the
    as-trained cells fly 30; the non-colliding max_steps=3 (success_steps=2 to fit) reaches every cell. For a
    run and a baseline alike."""
    import ldvrl_bench.evaluation.evaluate as ev

    flown: list[tuple[int, int]] = []
    real = ev.make_env

    def spy(*args, **kwargs):
        env = real(*args, **kwargs)
        cfg = env.unwrapped.config
        flown.append((cfg.n_obstacles, cfg.max_steps))
        return env

    monkeypatch.setattr(ev, "make_env", spy)
    model = str(shipped_file("dqn-depth-stack.pt"))
    res = runner.invoke(app, ["evaluate", "--suite", "generalisation", "--condition", "obstacles-x2",
                              "--condition", "as-trained", "--run", model, "--policy", "servo", "--episodes", "1",
                              "--env-set", "n_obstacles=30", "--env-set", "max_steps=3", "--env-set", "success_steps=2",
                              "--n-boot", "100",
                              "--no-progress", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output[res.output.index("{"):])
    cells = [(c["policy"], c["condition"]) for c in out["cells"]]
    assert cells == [(model, "obstacles-x2"), (model, "as-trained"), ("servo", "obstacles-x2"),
                     ("servo", "as-trained")]
    assert flown == [(80, 3), (30, 3), (80, 3), (30, 3)]
    assert all(c["summary"]["mean_length"] <= 3 for c in out["cells"])


def test_domain_random_preset_trains_two_episodes(tmp_path):
    from ldvrl_bench.runs.config import TRAINING_PRESETS

    preset = TRAINING_PRESETS["domain-random"]
    assert preset["env_kwargs"]["world_seed"] is None and preset["env_kwargs"]["mirror_path"] == "random"
    lo = preset["env_kwargs"]["target_speed_mps"] * (1 - preset["env_kwargs"]["speed_jitter"])
    hi = preset["env_kwargs"]["target_speed_mps"] * (1 + preset["env_kwargs"]["speed_jitter"])
    assert lo <= 1.0 and hi >= 2.5  # the suite's speeds are inside the training range
    out = tmp_path / "dr"
    res = runner.invoke(app, ["train", "--preset", "tuned", "--env-preset", "domain-random", "--episodes", "2",
                              "--env-set", "max_steps=8", "--env-set", "success_steps=4",
                              "--set", "learning_starts=16", "--set", "batch_size=4", "--no-tensorboard",
                              "--no-progress", "--out", str(out)])
    assert res.exit_code == 0, res.output
    rec = json.loads((out / "config.json").read_text())["config"]
    assert rec["run"]["wrappers"] == [[n, kw] for n, kw in preset["wrappers"]]
    assert rec["env"]["world_seed"] is None and rec["env"]["max_steps"] == 8  # --env-set over the preset
    assert (out / "model.pt").is_file()
    msg = one_line_error(runner.invoke(app, ["train", "--env-preset", "chaos", "--out", str(tmp_path / "x")]))
    assert "unknown env preset 'chaos'" in msg


def test_obstacle_preset_spans_the_suite_densities_and_nothing_else_of_domain_random_changes():
    from ldvrl_bench.evaluation.suite import CONDITIONS
    from ldvrl_bench.runs.config import TRAINING_PRESETS
    from ldvrl_bench.sim import EnvConfig

    base, dense = TRAINING_PRESETS["domain-random"], TRAINING_PRESETS["domain-random-obstacles"]
    assert dense["wrappers"] == base["wrappers"]
    assert dense["env_kwargs"] == {**base["env_kwargs"], "n_obstacles": 50, "obstacle_jitter": 0.6}
    assert EnvConfig(**dense["env_kwargs"]).obstacle_count_range == (20, 80)  # 50 * 0.4 and 50 * 1.6
    assert CONDITIONS["obstacles-x2"].env_overrides["n_obstacles"] == 80  # the densest condition is inside it


def test_a_kept_cell_belongs_to_its_model_file(tmp_path):
    """A run retrained (or a model re-shipped) under the same path must be flown again, not reported with the
    old model's episodes: the cell key holds the model file's sha256."""
    import shutil

    from ldvrl_bench.evaluation.suite import run_suite

    def train(seed: int, out) -> None:
        res = runner.invoke(app, ["train", "--env", "toy", "--episodes", "2", "--seed", str(seed), "--set",
                                  "learning_starts=8", "--set", "batch_size=4", "--no-tensorboard", "--no-progress",
                                  "--out", str(out)])
        assert res.exit_code == 0, res.output

    train(0, tmp_path / "a")
    train(1, tmp_path / "b")
    assert (tmp_path / "a" / "model.pt").read_bytes() != (tmp_path / "b" / "model.pt").read_bytes()
    run = tmp_path / "run.pt"
    shutil.copy(tmp_path / "a" / "model.pt", run)
    out = tmp_path / "suite"
    kw = dict(runs=[str(run)], episodes=1, n_boot=100, out_dir=out, conditions=["as-trained"])
    log = io.StringIO()
    run_suite("smoke", log=log, **kw)
    run_suite("smoke", log=log, **kw)
    assert log.getvalue().count("done before, kept") == 1  # same model file: the cell is kept
    shutil.copy(tmp_path / "b" / "model.pt", run)  # "retrained" under the same path
    log = io.StringIO()
    run_suite("smoke", log=log, **kw)
    assert "done before, kept" not in log.getvalue()
    cell = json.loads(next((out / "cells").glob("*.json")).read_text())
    assert cell["key"]["model_sha256"] == __import__("hashlib").sha256(run.read_bytes()).hexdigest()

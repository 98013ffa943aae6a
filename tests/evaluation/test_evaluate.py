import csv
import json

import numpy as np
import pytest

from ldvrl_bench.agents.dqn import DQNConfig
from ldvrl_bench.agents.networks import NetworkConfig
from ldvrl_bench.evaluation.evaluate import evaluate, summarize
from ldvrl_bench.evaluation.plots import band, moving_average, plot_runs
from ldvrl_bench.runs.config import RunConfig
from ldvrl_bench.training.loop import train

TINY_ENV = {"width": 32, "height": 32, "n_frames": 2, "max_steps": 20, "success_steps": 15}


def test_summarize_reports_every_metric_with_a_ci():
    recs = [{"length": 10, "return": 1.0, "success": True, "collision": False, "lost": False, "outcome": "success"},
            {"length": 4, "return": -1.0, "success": False, "collision": True, "lost": False, "outcome": "collision"},
            {"length": 6, "return": -0.5, "success": False, "collision": False, "lost": True, "outcome": "lost"}]
    s = summarize(recs, n_boot=20_000)
    assert s["success_rate"] == pytest.approx(1 / 3) and s["mean_length"] == pytest.approx(20 / 3)
    assert s["mean_return"] == pytest.approx(-0.5 / 3) and s["collision_rate"] == pytest.approx(1 / 3)
    assert s["lost_rate"] == pytest.approx(1 / 3)
    # 3 episodes resampled: 27 equally likely triples; all-failures has probability 8/27 = 0.30 > 0.025 and
    # all-successes 1/27 = 0.037 > 0.025, so the 95% interval spans the whole [0, 1]; lengths: all-4 and all-10
    # triples (1/27 each) are the extremes.
    assert s["success_rate_ci95"] == [0.0, 1.0]
    assert s["mean_length_ci95"] == [4.0, 10.0]
    assert s["outcomes"] == {"success": 1, "collision": 1, "lost": 1}


def test_summarize_reports_95_percent_intervals():
    """400 episodes, half successes of length 50, half losses of length 10: each interval's width follows from
    the standard error by hand (a 90% interval labelled ci95 is 16% narrower and fails)."""
    win = {"length": 50, "return": 5.0, "success": True, "collision": False, "lost": False, "outcome": "success"}
    loss = {"length": 10, "return": -1.0, "success": False, "collision": False, "lost": True, "outcome": "lost"}
    s = summarize([win, loss] * 200)
    # success: SE = sqrt(0.25 / 400) = 0.025 -> width 2 * 1.96 * 0.025 = 0.098 (90%: 0.082)
    lo, hi = s["success_rate_ci95"]
    assert 0.092 <= hi - lo <= 0.104
    # length = 10 + 40 * success: SE = 40 * 0.025 = 1.0 -> width 3.92 (90%: 3.29)
    lo, hi = s["mean_length_ci95"]
    assert s["mean_length"] == 30.0 and 3.68 <= hi - lo <= 4.16
    assert s["collision_rate_ci95"] == [0.0, 0.0]
    assert s["outcomes"] == {"success": 200, "lost": 200}


def test_baselines_through_the_same_evaluation():
    servo = evaluate(policy="servo", env="toy", episodes=10, seeds=[0, 1], n_boot=500)
    rand = evaluate(policy="random", env="toy", episodes=10, seeds=[0, 1], n_boot=500)
    assert servo["pooled"]["episodes"] == 20
    assert servo["pooled"]["success_rate"] > rand["pooled"]["success_rate"] + 0.5
    assert servo["pooled"]["mean_return"] > rand["pooled"]["mean_return"]
    assert {r["env_seed"] % 2 for r in servo["episodes"]} == {1}  # held-out (odd) seeds
    with pytest.raises(ValueError, match="either"):
        evaluate()
    with pytest.raises(ValueError, match="policy"):
        evaluate(policy="greedy", env="toy")


def test_evaluate_trained_runs_pools_and_reports_per_run(tmp_path):
    cfg = DQNConfig(learning_starts=20, buffer_size=200, batch_size=4, network=NetworkConfig(fc_dims=(16,)))
    for s in (0, 1):
        train(RunConfig(episodes=2, seed=s, env="toy", env_kwargs=TINY_ENV, torch_threads=1, tensorboard=False),
              cfg, tmp_path / f"s{s}", progress=False)
    res = evaluate([tmp_path / "s0", tmp_path / "s1"], episodes=3, seeds=[5], n_boot=200)
    assert res["pooled"]["episodes"] == 6 and len(res["per_source"]) == 2
    assert all(r["length"] <= TINY_ENV["max_steps"] for r in res["episodes"])
    with pytest.raises(ValueError, match="model.pt"):
        evaluate([tmp_path / "missing"])


def _fake_run(d, algo, seed, lengths, env=None):
    d.mkdir(parents=True)
    cfg = {"run": {"algo": algo, "seed": seed, "input_kind": "depth"},
           "agent": {"preset": "paper", "network": {"encoder": "stack"}}}
    if env is not None:
        cfg["env"] = env
    (d / "config.json").write_text(json.dumps({"config": cfg}))
    with open(d / "episodes.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["episode", "length", "return", "success"])
        w.writeheader()
        for i, n in enumerate(lengths):
            w.writerow({"episode": i + 1, "length": n, "return": 0.5 * n, "success": int(n >= 50)})


def test_plot_writes_figs_8_to_11_with_a_band_over_seeds(tmp_path):
    rng = np.random.default_rng(0)
    runs = []
    for algo in ("dqn", "ddpg"):
        for s in range(3):
            d = tmp_path / f"{algo}{s}"
            _fake_run(d, algo, s, np.clip(np.arange(60) + rng.integers(0, 5, 60), 1, 50))
            runs.append(d)
    res = plot_runs(runs, tmp_path / "plots", window=5, success_steps=50)
    names = sorted(p.split("/")[-1] for p in res["figures"])
    assert names == ["dqn_vs_ddpg.png", "fig10_dqn_return.png", "fig11_ddpg_return.png",
                     "fig8_dqn_length.png", "fig9_ddpg_length.png"]
    for f in res["figures"]:
        with open(f, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    assert {g["seeds"] for g in res["groups"]} == {3}
    assert (tmp_path / "plots" / "curves_summary.md").read_text().count("|") > 10
    with pytest.raises(ValueError, match="not a training run"):
        plot_runs([tmp_path / "nope"], tmp_path / "plots")


def test_plot_groups_runs_of_another_env_apart(tmp_path):
    """Same agent settings, another reward or world: another curve, not more seeds of the same one."""
    lengths = np.full(20, 30)
    envs = {"a0": {"reward": {"variant": "ldvrl"}}, "a1": {"reward": {"variant": "ldvrl"}},
            "b0": {"reward": {"variant": "paper-normalised"}},
            "c0": {"reward": {"variant": "ldvrl"}, "world_seed": None}}
    for name, env in envs.items():
        _fake_run(tmp_path / name, "dqn", int(name[1]), lengths, env=env)
    res = plot_runs([tmp_path / n for n in envs], tmp_path / "plots", window=5)
    by_label = {g["group"]: g["seeds"] for g in res["groups"]}
    assert len(by_label) == 3 and sorted(by_label.values()) == [1, 1, 2]
    assert by_label["DQN (paper, stack, depth, reward paper-normalised)"] == 1
    assert sum(label.startswith("DQN (paper, stack, depth) #") for label in by_label) == 2


def test_curve_helpers():
    np.testing.assert_allclose(moving_average(np.array([1.0, 3.0, 5.0, 7.0]), 2), [1.0, 2.0, 4.0, 6.0])
    mean, lo, hi = band([np.array([1.0, 2.0]), np.array([3.0, 4.0, 9.0])])
    np.testing.assert_allclose(mean, [2.0, 3.0])
    # two seeds: resample means are 1, 2 or 3 at epoch 1 (2, 3 or 4 at epoch 2); the 2.5/97.5 percentiles
    # are the extremes, i.e. the band spans the two curves exactly
    np.testing.assert_allclose(lo, [1.0, 2.0])
    np.testing.assert_allclose(hi, [3.0, 4.0])
    # 3 seeds of episode lengths at the bounds 1 and 50: a t-band would reach -8..75; this one stays in 1..50
    curves = [np.full(4, 1.0), np.full(4, 50.0), np.full(4, 50.0)]
    _, lo, hi = band(curves)
    assert np.all(lo >= 1.0) and np.all(hi <= 50.0) and np.all(lo < hi)


def test_runtime_policies_evaluate_like_their_run(tmp_path):
    from ldvrl_bench.runs.model_files import load_model

    cfg = DQNConfig(learning_starts=20, buffer_size=200, batch_size=4, network=NetworkConfig(fc_dims=(16,)))
    train(RunConfig(episodes=2, seed=0, env="toy", env_kwargs=TINY_ENV, torch_threads=1, tensorboard=False),
          cfg, tmp_path / "r", progress=False)
    agent, rec = load_model(tmp_path / "r" / "model.pt")
    by_run = evaluate([tmp_path / "r"], episodes=3, seeds=[2], n_boot=100)
    by_policy = evaluate(policies=[("torch", agent.as_policy(), agent.spec)], env="toy",
                         env_kwargs=rec["env_config"], episodes=3, seeds=[2], n_boot=100)
    strip = [{k: v for k, v in r.items() if k != "source"} for r in by_run["episodes"]]
    assert strip == [{k: v for k, v in r.items() if k != "source"} for r in by_policy["episodes"]]
    assert by_policy["per_source"][0]["source"] == "torch"
    with pytest.raises(ValueError, match="not several"):
        evaluate([tmp_path / "r"], policies=[("torch", agent.as_policy(), agent.spec)])

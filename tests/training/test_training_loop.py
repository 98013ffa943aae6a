import csv
import json

import numpy as np
import pytest
import torch

from ldvrl_bench.agents.ddpg import DDPGConfig
from ldvrl_bench.agents.dqn import DQNConfig
from ldvrl_bench.agents.networks import NetworkConfig
from ldvrl_bench.runs.config import RunConfig
from ldvrl_bench.runs.model_files import load_model
from ldvrl_bench.runs.rundir import TIME_FIELDS
from ldvrl_bench.sim.episodes import run_episodes
from ldvrl_bench.sim.toy_env import ToyTrackingEnv
from ldvrl_bench.training.loop import train
from ldvrl_runtime.seeds import eval_env_seed, train_env_seed

SMALL_NET = NetworkConfig(fc_dims=(64, 64), head_hidden=(64,))
#: a smaller toy world for the plumbing tests (the learning test uses the default one)
TINY_ENV = {"width": 32, "height": 32, "n_frames": 2, "max_steps": 20, "success_steps": 15}
TOY = {"env_kwargs": TINY_ENV, "torch_threads": 1}


def rows_of(run_dir):
    with open(run_dir / "episodes.csv", newline="") as fh:
        return [{k: v for k, v in r.items() if k not in TIME_FIELDS} for r in csv.DictReader(fh)]


def test_dqn_learns_the_toy_task(tmp_path):
    """A broken update, target, bootstrapping or replay fails this.

    The toy task with ``reward_delay=1, lost_reward=0`` gives no reward that depends on the current
    action, so telling actions apart needs bootstrapped values (a gamma=0 or target-less learner reaches
    0-25% success here; random play ~16%, return ~4; the servo 100%, ~27).
    """
    env_kwargs = {"reward_delay": 1, "lost_reward": 0.0}
    cfg = DQNConfig.tuned(learning_starts=200, buffer_size=5000, batch_size=32, learning_rate=1e-3,
                          target_update_interval=100, exploration_fraction=0.4, precision="fp32",
                          network=SMALL_NET)
    rc = RunConfig(algo="dqn", episodes=40, seed=0, env="toy", env_kwargs=env_kwargs, checkpoint_every=100,
                   tensorboard=False, torch_threads=1)
    res = train(rc, cfg, tmp_path / "run", progress=False)
    assert res.episodes_done == 40
    agent, _ = load_model(tmp_path / "run" / "model.pt")
    env = ToyTrackingEnv(**env_kwargs)
    seeds = [eval_env_seed(0, i) for i in range(20)]
    greedy = run_episodes(agent.policy(), env, seeds)
    rng = np.random.default_rng(0)
    rand = run_episodes(lambda o: int(rng.integers(8)), env, seeds)
    greedy_return = np.mean([r["return"] for r in greedy])
    assert np.mean([r["success"] for r in greedy]) >= 0.8
    assert greedy_return >= 14.0
    assert greedy_return > np.mean([r["return"] for r in rand]) + 8.0


def _tiny_dqn():
    return DQNConfig(learning_starts=30, buffer_size=300, batch_size=8, target_update_interval=20,
                     learning_rate=1e-3, network=NetworkConfig(fc_dims=(16,)))


def test_resumed_run_matches_an_uninterrupted_one(tmp_path):
    rc = RunConfig(algo="dqn", episodes=6, seed=3, env="toy", **TOY, checkpoint_every=2, tensorboard=True)
    full = train(rc, _tiny_dqn(), tmp_path / "full", progress=False)
    part = train(rc, _tiny_dqn(), tmp_path / "part", progress=False, stop_after_episodes=5)
    assert part.episodes_done == 5 and not (tmp_path / "part" / "summary.json").exists()
    latest = json.loads((tmp_path / "part" / "checkpoints" / "LATEST").read_text())
    assert latest["episode"] == 4  # episode 5 finished after the last checkpoint: it is redone
    resumed = train(rc, _tiny_dqn(), tmp_path / "part", resume=True, progress=False)
    assert resumed.episodes_done == 6 and resumed.global_step == full.global_step
    assert rows_of(tmp_path / "part") == rows_of(tmp_path / "full")
    a, _ = load_model(tmp_path / "full" / "model.pt")
    b, _ = load_model(tmp_path / "part" / "model.pt")
    for p, q in zip(a.q.parameters(), b.q.parameters(), strict=True):
        assert torch.equal(p, q)
    # only the newest checkpoint is kept
    assert [p.name for p in (tmp_path / "part" / "checkpoints").glob("ckpt-*")] == ["ckpt-000006"]


def test_episode_seeds_are_deterministic_and_held_out(tmp_path):
    rc = RunConfig(algo="dqn", episodes=3, seed=1, env="toy", **TOY, tensorboard=False)
    train(rc, _tiny_dqn(), tmp_path / "a", progress=False)
    rows = rows_of(tmp_path / "a")
    assert [int(r["env_seed"]) for r in rows] == [train_env_seed(1, int(r["env_episode"])) for r in rows]
    train_seeds = {train_env_seed(s, k) for s in range(5) for k in range(1000)}
    eval_seeds = {eval_env_seed(s, k) for s in range(5) for k in range(1000)}
    assert not train_seeds & eval_seeds
    train(rc, _tiny_dqn(), tmp_path / "b", progress=False)
    assert rows_of(tmp_path / "a") == rows_of(tmp_path / "b")


def test_run_directory_contents_and_records(tmp_path):
    rc = RunConfig(algo="dqn", episodes=2, seed=0, env="toy", **TOY, tensorboard=True)
    train(rc, _tiny_dqn(), tmp_path / "r", progress=False)
    d = tmp_path / "r"
    rec = json.loads((d / "config.json").read_text())
    assert rec["seed"] == 0 and "torch" in rec["versions"] and "cpu_model" in rec["machine"]
    assert rec["config"]["agent"]["learning_starts"] == 30 and rec["config"]["run"]["env"] == "toy"
    summary = json.loads((d / "summary.json").read_text())["results"]
    assert summary["episodes"] == 2 and summary["peak_rss_bytes"] > 0
    assert summary["warmup"]["steps"] == 30
    assert any((d / "tb").iterdir())
    rows = rows_of(d)
    assert len(rows) == 2 and all(r["outcome"] in {"success", "lost", "truncated"} for r in rows)


def test_existing_run_and_broken_checkpoints_give_clear_errors(tmp_path):
    rc = RunConfig(algo="dqn", episodes=2, seed=0, env="toy", **TOY, checkpoint_every=1, tensorboard=False)
    train(rc, _tiny_dqn(), tmp_path / "r", progress=False)
    with pytest.raises(ValueError, match="already holds a run"):
        train(rc, _tiny_dqn(), tmp_path / "r", progress=False)
    with pytest.raises(ValueError, match="config differs"):
        train(rc, DQNConfig(**{**_tiny_dqn().__dict__, "learning_rate": 0.1}), tmp_path / "r", resume=True,
              progress=False)
    agent_pt = tmp_path / "r" / "checkpoints" / "ckpt-000002" / "agent.pt"
    agent_pt.write_bytes(agent_pt.read_bytes()[:1000])
    with pytest.raises(ValueError, match="agent.pt"):
        train(RunConfig(**{**rc.to_dict(), "episodes": 3}), _tiny_dqn(), tmp_path / "r", resume=True,
              progress=False)
    (tmp_path / "r" / "checkpoints" / "LATEST").write_text("{not json")
    with pytest.raises(ValueError, match="LATEST"):
        train(rc, _tiny_dqn(), tmp_path / "r", resume=True, progress=False)
    with pytest.raises(ValueError, match="config.json"):
        train(rc, _tiny_dqn(), tmp_path / "nothing", resume=True, progress=False)


def test_ddpg_trains_resumes_and_saves_a_policy(tmp_path):
    cfg = DDPGConfig(learning_starts=30, buffer_size=300, batch_size=8, network=NetworkConfig(fc_dims=(16,)))
    rc = RunConfig(algo="ddpg", episodes=3, seed=0, env="toy", **TOY, checkpoint_every=1, tensorboard=False)
    full = train(rc, cfg, tmp_path / "full", progress=False)
    train(rc, cfg, tmp_path / "part", progress=False, stop_after_episodes=2)
    train(rc, cfg, tmp_path / "part", resume=True, progress=False)
    assert rows_of(tmp_path / "part") == rows_of(tmp_path / "full")
    agent, rec = load_model(tmp_path / "full" / "model.pt")
    assert rec["algo"] == "ddpg" and full.summary["train_steps"] > 0
    # the resumed run ends with exactly the uninterrupted run's actor (bit for bit), hence the same actions
    resumed, _ = load_model(tmp_path / "part" / "model.pt")
    for p, q in zip(agent.actor.parameters(), resumed.actor.parameters(), strict=True):
        assert torch.equal(p, q)
    obs, _ = ToyTrackingEnv(**TINY_ENV).reset(seed=0)
    assert agent.policy()(obs) == resumed.policy()(obs) == int(np.argmax(agent.scores(obs)))


def test_rgb_and_lstm_variants_train(tmp_path):
    cfg = DQNConfig(learning_starts=20, buffer_size=200, batch_size=4,
                    network=NetworkConfig(encoder="lstm", fc_dims=(16, 8)))
    rc = RunConfig(algo="dqn", episodes=1, seed=0, env="toy", **TOY, input_kind="rgb", tensorboard=False)
    res = train(rc, cfg, tmp_path / "r", progress=False)
    assert res.summary["train_steps"] > 0
    agent, _ = load_model(tmp_path / "r" / "model.pt")
    assert agent.spec.input_kind == "rgb" and agent.config.network.encoder == "lstm"


def test_run_config_validation():
    for field, value in [("algo", "ppo"), ("episodes", 0), ("env", "atari"), ("input_kind", "seg"),
                         ("checkpoint_every", 0), ("torch_threads", 0)]:
        with pytest.raises(ValueError, match=field):
            RunConfig(**{field: value})


def test_ship_model_adds_sha256_to_the_manifest(tmp_path):
    import hashlib

    from ldvrl_bench.models.ship import ship_model

    rc = RunConfig(algo="dqn", episodes=1, seed=0, env="toy", **TOY, tensorboard=False)
    train(rc, _tiny_dqn(), tmp_path / "r", progress=False)
    wd = tmp_path / "weights"
    wd.mkdir()
    (wd / "other.cfg").write_text("[net]\n")
    (wd / "manifest.json").write_text(json.dumps({"format": "x", "files": {"other.cfg": {"sha256": "ab"},
                                                                          "gone.cfg": {"sha256": "cd"}}}))
    ship_model(tmp_path / "r", wd, "dqn-test")
    m = json.loads((wd / "manifest.json").read_text())
    assert m["files"]["other.cfg"] == {"sha256": "ab"}  # merged, not rewritten
    assert "gone.cfg" not in m["files"]  # entries of files no longer there are dropped
    digest = hashlib.sha256((wd / "dqn-test.pt").read_bytes()).hexdigest()
    assert m["files"]["dqn-test.pt"]["sha256"] == digest
    agent, _ = load_model(wd / "dqn-test.pt")
    assert agent.algo == "dqn"
    with pytest.raises(ValueError, match="model.pt"):
        ship_model(tmp_path / "nothing", wd, "x")


def test_toy_task_is_a_registered_gymnasium_env(tmp_path):
    import gymnasium as gym

    from ldvrl_bench import TOY_ENV_ID
    from ldvrl_bench.sim.envs import env_config_dict, env_id, make_env

    env = gym.make(TOY_ENV_ID, width=32, height=32, n_frames=2)
    obs, _ = env.reset(seed=0)
    assert obs["depth_frames"].shape == (2, 32, 32) and env.action_space.n == 8
    assert env_id("toy") == TOY_ENV_ID == env_id(TOY_ENV_ID)
    assert env_config_dict(make_env("toy", {"max_steps": 7}, "depth"))["max_steps"] == 7
    with pytest.raises(ValueError, match="ldvrl/UAVTracking-v0"):
        env_id("atari")
    # a run named by the Gymnasium id trains like one named "toy"
    rc = RunConfig(algo="dqn", episodes=2, seed=1, env=TOY_ENV_ID, **TOY, tensorboard=False)
    train(rc, _tiny_dqn(), tmp_path / "id", progress=False)
    train(RunConfig(**{**rc.to_dict(), "env": "toy"}), _tiny_dqn(), tmp_path / "alias", progress=False)
    assert rows_of(tmp_path / "id") == rows_of(tmp_path / "alias")


def test_run_config_from_dict_follows_the_config_rule():
    assert RunConfig.from_dict({"algo": "ddpg"}) == RunConfig(algo="ddpg")  # missing keys: defaults
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['epsiodes'\]"):
        RunConfig.from_dict({"epsiodes": 3})
    with pytest.raises(ValueError, match="RunConfig.seed must be an integer"):
        RunConfig.from_dict({"seed": "one"})


def test_ddpg_logs_its_noise_as_noise_std_and_resumes_an_old_epsilon_csv(tmp_path):
    from ldvrl_bench.runs.rundir import read_rows

    cfg = DDPGConfig(learning_starts=20, buffer_size=200, batch_size=4, exploration_noise=0.3,
                     network=NetworkConfig(fc_dims=(8,)))
    rc = RunConfig(algo="ddpg", episodes=3, seed=0, env="toy", **TOY, checkpoint_every=1, tensorboard=False)
    train(rc, cfg, tmp_path / "r", progress=False, stop_after_episodes=2)
    csv_path = tmp_path / "r" / "episodes.csv"
    header = csv_path.read_text().splitlines()[0].split(",")
    assert "noise_std" in header and "epsilon" not in header
    assert [r["noise_std"] for r in rows_of(tmp_path / "r")] == ["0.3", "0.3"]
    # a run written before the rename: its CSV says epsilon; resume reads it and continues under the new name
    csv_path.write_text(csv_path.read_text().replace("noise_std", "epsilon", 1))
    assert read_rows(csv_path, "noise_std")[0]["noise_std"] == "0.3"
    train(rc, cfg, tmp_path / "r", resume=True, progress=False)
    rows = rows_of(tmp_path / "r")
    assert len(rows) == 3 and all(r["noise_std"] == "0.3" for r in rows)
    # DQN keeps epsilon: it is one
    train(RunConfig(episodes=1, env="toy", **TOY, tensorboard=False), _tiny_dqn(), tmp_path / "d", progress=False)
    assert "epsilon" in (tmp_path / "d" / "episodes.csv").read_text().splitlines()[0]


def test_summary_reports_checkpoint_time_and_a_checkpoint_is_small_for_a_short_run(tmp_path):
    rc = RunConfig(algo="dqn", episodes=2, seed=0, env="toy", **TOY, checkpoint_every=1, tensorboard=False)
    res = train(rc, DQNConfig(learning_starts=30, buffer_size=10_000, batch_size=8,
                              network=NetworkConfig(fc_dims=(16,))), tmp_path / "r", progress=False)
    assert res.summary["time_s"]["checkpoint_s"] > 0
    ck = tmp_path / "r" / "checkpoints" / "ckpt-000002"
    frames = np.load(ck / "replay_frames.npy")
    # every observation written so far (one per step plus one per reset, warm-up included), not 11,001 slots
    resets = int(rows_of(tmp_path / "r")[-1]["env_episode"]) + 1
    assert frames.shape[0] == res.global_step + resets < 200


#: the real tracking env, shrunk: 32 x 32 frames (a 40 deg FOV keeps the car ~7 px tall, so rewards vary), 2 frames,
#: 4 obstacles, episodes of at most 4 steps, and a non-default depth range that must reach the agent's spec
UAV_ENV = {"n_obstacles": 4, "frame_width": 32, "frame_height": 32, "n_frames": 2, "fov_deg": 40.0,
           "max_depth_m": 15.0, "success_steps": 4, "max_steps": 4}


def test_dqn_trains_on_the_real_uav_env_end_to_end_and_resumes_exactly(tmp_path):
    """The loop on ldvrl/UAVTracking-v0 (not the toy): rows, seeds, the saved model and an exact resume."""
    from ldvrl_bench import ENV_ID
    from ldvrl_bench.sim import EnvConfig, TrackingEnv
    from ldvrl_bench.sim.episodes import run_episodes
    from ldvrl_runtime.frames import FrameSpec

    cfg = DQNConfig(learning_starts=6, buffer_size=60, batch_size=4, target_update_interval=5, learning_rate=1e-3,
                    network=NetworkConfig(fc_dims=(16,)))
    rc = RunConfig(algo="dqn", episodes=4, seed=2, env=ENV_ID, env_kwargs=UAV_ENV, checkpoint_every=2,
                   tensorboard=False, torch_threads=1)
    full = train(rc, cfg, tmp_path / "full", progress=False)
    assert full.episodes_done == 4
    rows = rows_of(tmp_path / "full")
    assert [int(r["episode"]) for r in rows] == [1, 2, 3, 4]
    # the warm-up (6 random steps) ran first on its own resets; every training episode has its own even seed
    assert int(rows[0]["env_episode"]) >= 1
    assert [int(r["env_seed"]) for r in rows] == [train_env_seed(2, int(r["env_episode"])) for r in rows]
    assert all(int(r["env_seed"]) % 2 == 0 for r in rows) and len({r["env_seed"] for r in rows}) == 4
    lengths = [int(r["length"]) for r in rows]
    assert all(1 <= n <= 4 for n in lengths)
    steps = [int(r["global_step"]) for r in rows]
    assert list(np.diff(steps)) == lengths[1:]  # global_step advances by each length
    assert all(r["outcome"] in {"success", "lost", "collision", "out_of_bounds", "truncated"} for r in rows)
    assert all((r["outcome"] == "success") == (r["success"] == "1") for r in rows)
    assert all(int(r["updates"]) == int(r["length"]) for r in rows)  # one update per step (train_frequency=1)
    assert len({r["return"] for r in rows}) > 1  # the rewards do depend on what happened
    summary = json.loads((tmp_path / "full" / "summary.json").read_text())["results"]
    assert summary["warmup"]["steps"] == 6 and summary["episodes"] == 4
    record = json.loads((tmp_path / "full" / "config.json").read_text())["config"]
    assert record["run"]["env"] == ENV_ID and EnvConfig.from_dict(record["env"]) == EnvConfig(**UAV_ENV)

    # the saved model loads, carries the env's frame spec (depth range included), and flies the real env
    agent, rec = load_model(tmp_path / "full" / "model.pt")
    assert rec["algo"] == "dqn"
    assert agent.spec == FrameSpec(width=32, height=32, n_frames=2, max_depth_m=15.0, input_kind="depth")
    env = TrackingEnv(**UAV_ENV)
    try:
        records = run_episodes(agent.policy(), env, [eval_env_seed(0, 0), eval_env_seed(0, 1)])
    finally:
        env.close()
    assert [1 <= r["length"] <= 4 for r in records] == [True, True]

    # killed after episode 3 (last checkpoint after episode 2), resumed: the same rows and the same weights
    train(rc, cfg, tmp_path / "part", progress=False, stop_after_episodes=3)
    resumed = train(rc, cfg, tmp_path / "part", resume=True, progress=False)
    assert resumed.global_step == full.global_step
    assert rows_of(tmp_path / "part") == rows
    b, _ = load_model(tmp_path / "part" / "model.pt")
    for p, q in zip(agent.q.parameters(), b.q.parameters(), strict=True):
        assert torch.equal(p, q)

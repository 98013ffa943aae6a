"""`ldvrl-bench dataset episodes`: what a recording holds is what the policy saw and did, on evaluate's seeds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ldvrl_bench.agents.baselines import ServoPolicy
from ldvrl_bench.cli import app
from ldvrl_bench.data.episodes import record_episodes
from ldvrl_bench.sim import EnvConfig, TrackingEnv
from ldvrl_bench.sim.episodes import run_episode
from ldvrl_runtime.frames import quantize_depth
from ldvrl_runtime.io import read_recording
from ldvrl_runtime.seeds import eval_env_seed

ROOT = Path(__file__).resolve().parents[2]
SHIPPED_DQN = ROOT / "weights" / "dqn-depth-stack.pt"
SHIPPED_RECORDING = ROOT / "datasets" / "dqn-episodes.npz"


def test_a_servo_recording_holds_the_observations_and_actions_of_the_episode_runner(tmp_path):
    res = record_episodes("servo", tmp_path / "servo.npz", episodes=2, seed=0)
    rec = read_recording(res["path"])
    a = rec.arrays
    assert [e["env_seed"] for e in rec.episodes] == [eval_env_seed(0, 0), eval_env_seed(0, 1)] == [1, 3]
    assert "q_values" not in a and "rgb" not in a and rec.header["recorder"]["policy"] == "servo"
    # the same episode flown by THE episode runner: same observations, same actions, same outcome
    env = TrackingEnv(EnvConfig(), obs_mode="full")
    seen: list[dict[str, np.ndarray]] = []
    servo = ServoPolicy()

    def logged(obs):
        seen.append(obs)
        return servo(obs)

    ref = run_episode(env, logged, 1)
    target_id = env.target_id
    env.close()
    rows = rec.rows(0)
    assert len(rows) == ref["length"] == rec.episodes[0]["length"] and rec.episodes[0]["outcome"] == ref["outcome"]
    replayed = ServoPolicy()
    assert a["actions"][rows].tolist() == [replayed(o) for o in seen]
    np.testing.assert_array_equal(a["depth_codes"][rows[3]], quantize_depth(seen[3]["depth_frames"], 20.0))
    np.testing.assert_array_equal(a["boxes"][rows[3]], seen[3]["bounding_box"])
    np.testing.assert_array_equal(a["target_mask"][rows[3]], seen[3]["seg_frames"][-1] == target_id)
    assert a["target_mask"][rows[3]].any()
    assert a["step"][rows].tolist() == list(range(len(rows)))


def test_an_existing_file_is_kept_unless_forced(tmp_path):
    out = tmp_path / "rec.npz"
    out.write_bytes(b"mine")
    with pytest.raises(ValueError, match="exists; pass --force to replace it"):
        record_episodes("servo", out, episodes=1)
    assert out.read_bytes() == b"mine"


def test_the_dataset_episodes_command(tmp_path):
    out = tmp_path / "rec.npz"
    res = CliRunner().invoke(app, ["dataset", "episodes", "--model", "servo", "--episodes", "1", "--out", str(out),
                                   "--no-progress", "--rgb"])
    assert res.exit_code == 0, res.output
    assert "decisions in 1 episode [1:" in res.stdout
    rec = read_recording(out)
    assert rec.arrays["rgb"].shape == (len(rec), 5, 72, 128, 3)
    bad = CliRunner().invoke(app, ["dataset", "episodes", "--model", "nope.pt", "--out", str(tmp_path / "x.npz")])
    assert bad.exit_code == 2 and "--model must be 'servo' or an existing .pt" in bad.stderr


def test_a_dqn_recording_stores_the_q_values_its_actions_maximise(tmp_path):
    res = record_episodes(str(SHIPPED_DQN), tmp_path / "dqn.npz", episodes=1, seed=0)
    rec = read_recording(res["path"])
    q = rec.arrays["q_values"]
    assert q.shape == (len(rec), 8)
    assert (q.argmax(axis=1) == rec.arrays["actions"]).all()
    assert rec.header["recorder"]["sha256"] == res["recorder"]["sha256"] and len(res["recorder"]["sha256"]) == 64


def test_the_shipped_recording_is_small_and_readable():
    rec = read_recording(SHIPPED_RECORDING)
    assert SHIPPED_RECORDING.stat().st_size < 2_000_000
    assert rec.header["recorder"]["policy"] == "dqn" and len(rec.episodes) == 5
    assert [e["env_seed"] for e in rec.episodes] == [1, 3, 5, 7, 9]

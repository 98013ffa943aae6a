"""The trained DQN shipped in weights/ is intact (sha256 in the manifest) and flies the default env."""

import hashlib
import json
from pathlib import Path

import numpy as np

from ldvrl_bench.runs.model_files import load_model
from ldvrl_bench.sim import TrackingEnv

WEIGHTS = Path(__file__).resolve().parents[2] / "weights"
NAME = "dqn-depth-stack"


def test_shipped_dqn_matches_its_manifest_entry():
    manifest = json.loads((WEIGHTS / "manifest.json").read_text())["files"]
    for fname in (f"{NAME}.pt", f"{NAME}.json"):
        data = (WEIGHTS / fname).read_bytes()
        assert manifest[fname]["sha256"] == hashlib.sha256(data).hexdigest()
        assert manifest[fname]["bytes"] == len(data)
    record = json.loads((WEIGHTS / f"{NAME}.json").read_text())
    assert record["config"]["config"]["run"]["algo"] == "dqn"


def test_shipped_dqn_acts_on_env_observations():
    agent, rec = load_model(WEIGHTS / f"{NAME}.pt")
    assert rec["algo"] == "dqn"
    env = TrackingEnv(n_obstacles=4)
    try:
        obs, _ = env.reset(seed=1)
        actions = []
        for _ in range(3):
            a = agent.greedy_action(obs)
            assert isinstance(a, int) and 0 <= a < 8
            actions.append(a)
            obs, *_ = env.step(a)
        # deterministic: the same observation gives the same greedy action
        assert agent.greedy_action(obs) == agent.greedy_action({k: np.copy(v) for k, v in obs.items()})
    finally:
        env.close()

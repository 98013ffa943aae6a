"""Why a policy loses a fast target: actions and UAV-target distance, step by step, beside the servo.

    python tools/fast_target_diagnosis.py MODEL.pt [SPEED_MPS] [EPISODES]

Flies MODEL (a run's model.pt or a snapshot) and the servo in the suite's reference world with the target at
SPEED_MPS (default 2.5) on the first EPISODES (default 30) validation-seed episodes, and prints per policy: the
outcomes, the share of each action, and the mean UAV-target distance 10 steps in and at the end
(docs/generalisation.md, phase 3). Validation seeds only: diagnosing on the test seeds would tune on them.
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from ldvrl_bench.agents.evaluation import apply_env_overrides, baseline_source, model_source
from ldvrl_bench.agents.suite import REFERENCE_ENV, suite_env_seeds
from ldvrl_runtime.actions import ACTION_NAMES


def diagnose(env, policy, seeds: list[int]) -> dict:
    actions: Counter[str] = Counter()
    outcomes: Counter[str] = Counter()
    at10, at_end = [], []
    for s in seeds:
        obs, _ = env.reset(seed=s)
        if hasattr(policy, "reset"):
            policy.reset(seed=s)
        dist = []
        while True:
            a = policy(obs)
            actions[ACTION_NAMES[a]] += 1
            obs, _, terminated, truncated, info = env.step(a)
            dist.append(info["target_distance_m"])
            if terminated or truncated:
                break
        outcomes[info["outcome"]] += 1
        at10.append(dist[min(9, len(dist) - 1)])
        at_end.append(dist[-1])
    env.close()
    total = sum(actions.values())
    return {"outcomes": dict(outcomes), "actions": {k: round(v / total, 3) for k, v in actions.most_common()},
            "distance_at_step10_m": round(float(np.mean(at10)), 2),
            "distance_at_end_m": round(float(np.mean(at_end)), 2)}


def main(argv: list[str]) -> None:
    model = Path(argv[0])
    speed = float(argv[1]) if len(argv) > 1 else 2.5
    episodes = int(argv[2]) if len(argv) > 2 else 30
    overrides = {**REFERENCE_ENV, "target_speed_mps": speed}
    seeds = suite_env_seeds("validation", episodes)
    env, policy = model_source(model, overrides)
    out = {str(model): diagnose(env, policy, seeds)}
    env, policy = baseline_source("servo", "uav", apply_env_overrides("uav", {}, overrides), "depth", 0)
    out["servo"] = diagnose(env, policy, seeds)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])

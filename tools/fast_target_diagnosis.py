"""Why a policy loses a fast (or a slow) target: actions and UAV-target distance, step by step, beside the servo.

    python tools/fast_target_diagnosis.py MODEL.pt[,MODEL2.pt...] [SPEED_MPS] [EPISODES] [--out FILE.json] [--split S]
        [--condition NAME]

Flies each MODEL (a run's model.pt or a snapshot) and the servo in the suite's reference world with the target at
SPEED_MPS (default 2.5) on the first EPISODES (default 30) validation-seed episodes, and prints per policy: the
outcomes (and what each collision struck: target, beam, obstacle, ground, or nothing left in contact), the share of
each action, the mean UAV-target distance 10 steps in, at the end and at its closest (docs/generalisation.md, phases
3-5), and how the lost episodes ended (their last 5 steps: the share of MoveForward, the distance and the box height
as those steps began; docs/experiments/lightweight.md, the slow target). For a mirror-symmetric model it also prints
which action each half of its mean Q (the network on the state, and on the mirrored state with the actions mirrored
back) would choose alone, and how often the two disagree. ``--condition`` flies a suite condition
(``ldvrl_bench.evaluation.suite.CONDITIONS``: its env changes and sensor wrappers) on top of that world, e.g.
``on-path`` (beams across the path). Validation seeds only (``--split``: one of the validation sets, default
"validation"): diagnosing on the test seeds would tune on them. ``--out`` also writes the figures as a result record
(machine and versions in its envelope).
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from ldvrl_bench.evaluation.evaluate import baseline_source, model_source
from ldvrl_bench.evaluation.suite import CONDITIONS, REFERENCE_ENV, VALIDATION_SPLITS, suite_env_seeds
from ldvrl_bench.runs.config import apply_env_overrides
from ldvrl_runtime.actions import ACTION_NAMES, Action, ActionSpeeds
from ldvrl_runtime.detectors.model_files import sha256_file
from ldvrl_runtime.fileio import write_json_atomic
from ldvrl_runtime.provenance import result_record


class MirrorSplit:
    """A mirror-symmetric model's policy that also records, at each step, the action its own half q(s, .)
    and its mirrored half q(mirror(s), mirror(.)) would each choose alone (the policy acts on their mean)."""

    def __init__(self, policy) -> None:
        self.policy = policy
        self.network = policy.policy.network
        self.own: Counter[str] = Counter()
        self.mirrored: Counter[str] = Counter()
        self.disagree = 0

    def __call__(self, obs) -> int:
        mean = self.policy.q_values_of(obs)
        self.network.mirror_symmetric = False
        try:
            own = self.policy.q_values_of(obs)
        finally:
            self.network.mirror_symmetric = True
        mirrored = 2.0 * mean - own  # the mean is (own + mirrored) / 2
        a_own, a_mirrored = int(np.argmax(own)), int(np.argmax(mirrored))
        self.own[ACTION_NAMES[a_own]] += 1
        self.mirrored[ACTION_NAMES[a_mirrored]] += 1
        self.disagree += a_own != a_mirrored
        return int(np.argmax(mean))

    def reset(self, seed=None) -> None:
        self.policy.reset(seed=seed)

    def summary(self) -> dict:
        total = sum(self.own.values())
        return {"own_half_actions": {k: round(v / total, 3) for k, v in self.own.most_common()},
                "mirrored_half_actions": {k: round(v / total, 3) for k, v in self.mirrored.most_common()},
                "halves_disagree": round(self.disagree / total, 3)}


def diagnose(env, policy, seeds: list[int]) -> dict:
    actions: Counter[str] = Counter()
    outcomes: Counter[str] = Counter()
    at10, at_end, closest = [], [], []
    struck: Counter[str] = Counter()
    approach: list[tuple[float, float, float]] = []  # per lost episode: its last 5 steps' approach
    for s in seeds:
        obs, _ = env.reset(seed=s)
        if hasattr(policy, "reset"):
            policy.reset(seed=s)
        dist, heights, acts = [], [], []
        while True:
            a = policy(obs)
            box = np.asarray(obs["bounding_box"], dtype=np.float64)
            heights.append(float(box[3] - box[1]))
            acts.append(a)
            actions[ACTION_NAMES[a]] += 1
            obs, _, terminated, truncated, info = env.step(a)
            dist.append(info["target_distance_m"])
            if terminated or truncated:
                break
        outcomes[info["outcome"]] += 1
        if info["outcome"] == "lost":
            k = max(0, len(acts) - 5)
            approach.append((float(np.mean([x == int(Action.MOVE_FORWARD) for x in acts[k:]])),
                             dist[k - 1] if k else float("nan"), heights[k]))
        if info["outcome"] == "collision":
            struck[_struck_body(env.unwrapped.world)] += 1
        closest.append(min(dist))
        at10.append(dist[min(9, len(dist) - 1)])
        at_end.append(dist[-1])
    env.close()
    total = sum(actions.values())
    return {"outcomes": dict(outcomes), "actions": {k: round(v / total, 3) for k, v in actions.most_common()},
            "distance_at_step10_m": round(float(np.mean(at10)), 2),
            "distance_at_end_m": round(float(np.mean(at_end)), 2),
            "closest_distance_m": round(float(np.mean(closest)), 2), "collided_with": dict(struck),
            "lost_approach": _approach_summary(approach)}


def _approach_summary(approach: list[tuple[float, float, float]]) -> dict | None:
    """How the lost episodes ended, over their last 5 steps: the share of MoveForward, and the UAV-target distance
    and box height (px) as those steps began (None: no episode was lost)."""
    if not approach:
        return None
    fwd, dist, height = (np.array(v) for v in zip(*approach, strict=True))
    return {"episodes": len(approach), "move_forward_share_last5": round(float(fwd.mean()), 3),
            "distance_5_steps_before_m": round(float(np.nanmean(dist)), 2),
            "box_height_5_steps_before_px": round(float(height.mean()), 1)}


def _struck_body(world) -> str:
    """What the UAV touches at the end of a collision step: the target, the ground, or an obstacle.

    The target drives on for the rest of the step after a hit, so "nothing" may be the target (or the UAV
    sank below the ground between contact checks); leaving the area is its own outcome, not counted here."""
    ids = world.uav_contacts()
    if world.target_id in ids:
        return "target"
    if world.ground_id in ids:
        return "ground"
    if ids & set(getattr(world, "overhang_ids", ())):
        return "beam"
    return "obstacle" if ids else "nothing (the target, moved on, or below the ground)"


def _option(argv: list[str], name: str) -> str | None:
    if name not in argv:
        return None
    k = argv.index(name)
    value = argv[k + 1]
    del argv[k:k + 2]
    return value


def main(argv: list[str]) -> None:
    argv = list(argv)
    out_file = _option(argv, "--out")
    split_name = _option(argv, "--split") or "validation"
    if split_name not in VALIDATION_SPLITS:
        raise SystemExit(f"error: --split {split_name!r} is not a validation split: choose one of "
                         f"{list(VALIDATION_SPLITS)}")
    models = [Path(m) for m in argv[0].split(",")]
    speed = float(argv[1]) if len(argv) > 1 else 2.5
    episodes = int(argv[2]) if len(argv) > 2 else 30
    condition_name = _option(argv, "--condition")
    if condition_name is not None and condition_name not in CONDITIONS:
        raise SystemExit(f"error: --condition {condition_name!r} is not a suite condition: choose one of "
                         f"{list(CONDITIONS)}")
    condition = CONDITIONS[condition_name] if condition_name else None
    overrides = {**REFERENCE_ENV, "target_speed_mps": speed, **(condition.env_overrides if condition else {})}
    wrappers = condition.wrappers if condition else ()
    seeds = suite_env_seeds(split_name, episodes)
    out = {}
    for model in models:
        env, policy = model_source(model, overrides, wrappers)
        network = getattr(getattr(policy, "policy", None), "network", None)  # a torch model's Q-network
        split = MirrorSplit(policy) if getattr(network, "mirror_symmetric", False) else None
        out[model.name] = diagnose(env, split or policy, seeds)
        if split is not None:
            out[model.name]["mirror_split"] = split.summary()
        out[model.name]["sha256"] = sha256_file(model)
    env, policy = baseline_source("servo", "uav", apply_env_overrides("uav", {}, overrides), "depth", 0, wrappers)
    out["servo"] = diagnose(env, policy, seeds)
    print(json.dumps(out, indent=1))
    if out_file is not None:
        config = {"models": [m.name for m in models], "target_speed_mps": speed, "episodes": episodes,
                  "split": split_name, "condition": condition_name,
                  "uav_top_speed_mps": ActionSpeeds().horizontal_mps,
                  "command": "python tools/fast_target_diagnosis.py " + " ".join(
                      [",".join(m.name for m in models), str(speed), str(episodes), "--split", split_name,
                       *(["--condition", condition_name] if condition_name else [])])}
        write_json_atomic(Path(out_file), result_record("fast-target-diagnosis", out, config=config))


if __name__ == "__main__":
    main(sys.argv[1:])

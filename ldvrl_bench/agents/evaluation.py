"""Evaluation of trained agents and baselines on held-out episodes, with bootstrap 95% CIs.

Held-out means: evaluation episode i under evaluation seed s resets the env with
``eval_env_seed(s, i)`` (odd), while training only ever uses even seeds (``train_env_seed``), so no
evaluation episode is one the agent trained on. Agents act greedily (no exploration noise).

Metrics per episode: success (info["is_success"]), length, return, collision (outcome "collision" or
"out_of_bounds"), target lost (outcome "lost"). Each metric's mean comes with a percentile bootstrap
95% confidence interval over episodes (10,000 resamples, seeded).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ldvrl_bench.agents.training import RunConfig, eval_env_seed, load_model, make_env
from ldvrl_runtime.stats import bootstrap_ci

POLICIES = ("random", "servo")
METRICS = ("success_rate", "mean_length", "mean_return", "collision_rate", "lost_rate")
_METRIC_FIELDS = {"success_rate": "success", "mean_length": "length", "mean_return": "return",
                  "collision_rate": "collision", "lost_rate": "lost"}


def run_episodes(policy: Callable[[dict[str, np.ndarray]], int], env: Any, env_seeds: Sequence[int],
                 reset: Callable[[], None] | None = None) -> list[dict[str, Any]]:
    """Play one episode per env seed with ``policy``; returns one record per episode."""
    records = []
    for s in env_seeds:
        if reset is not None:
            reset()
        obs, info = env.reset(seed=int(s))
        ret, length = 0.0, 0
        while True:
            obs, r, term, trunc, info = env.step(policy(obs))
            ret += float(r)
            length += 1
            if term or trunc:
                break
        outcome = str(info.get("outcome", "terminated" if term else "truncated"))
        records.append({"env_seed": int(s), "length": length, "return": ret, "outcome": outcome,
                        "success": bool(info.get("is_success", False)),
                        "collision": outcome in ("collision", "out_of_bounds"), "lost": outcome == "lost"})
    return records


def summarize(records: Sequence[dict[str, Any]], *, n_boot: int = 10_000, seed: int = 0) -> dict[str, Any]:
    """Means and bootstrap 95% CIs of the metrics over ``records``.

    Returns:
        {"episodes": n, "<metric>": mean, "<metric>_ci95": [lo, hi], ..., "outcomes": {outcome: count}}.
    """
    if not records:
        raise ValueError("no episodes to summarise")
    out: dict[str, Any] = {"episodes": len(records)}
    for metric, key in _METRIC_FIELDS.items():
        vals = np.array([float(r[key]) for r in records])
        out[metric] = float(vals.mean())
        out[f"{metric}_ci95"] = list(bootstrap_ci(vals, n_boot=n_boot, seed=seed))
    outcomes: dict[str, int] = {}
    for r in records:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    out["outcomes"] = outcomes
    return out


def baseline_policy(name: str, env_name: str, env: Any, seed: int) -> tuple[Callable[..., int], Callable[[], None]]:
    """(policy, reset) of a baseline: "random" or "servo" (the lead's baselines for the UAV env)."""
    if name not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, got {name!r}")
    if env_name == "toy":
        from ldvrl_bench.agents.toy_env import toy_servo_action

        if name == "servo":
            return (lambda obs: toy_servo_action(obs, env.width)), (lambda: None)
        rng = np.random.default_rng(seed)
        return (lambda obs: int(rng.integers(env.action_space.n))), (lambda: None)
    from ldvrl_bench.agents.baselines import RandomPolicy, ServoPolicy

    cfg = env.config
    pol = RandomPolicy(seed) if name == "random" else ServoPolicy(width=cfg.frame_width, height=cfg.frame_height)
    return pol, pol.reset


def _build_from_model(model: Path) -> tuple[Any, Callable[..., int], Callable[[], None]]:
    agent, rec = load_model(model)
    rc = RunConfig.from_dict(rec["run_config"])
    env_kwargs = rec.get("env_config") or rc.env_kwargs  # the full env config the run trained in
    return make_env(rc.env, env_kwargs, rc.input_kind), agent.policy(), (lambda: None)


def _build_baseline(policy: str, env: str, env_kwargs: dict[str, Any], input_kind: str,
                    seed: int) -> tuple[Any, Callable[..., int], Callable[[], None]]:
    e = make_env(env, env_kwargs, input_kind)
    pol, reset = baseline_policy(policy, env, e, seed=seed)
    return e, pol, reset


def evaluate(runs: Sequence[str | Path] = (), policy: str | None = None, *, episodes: int = 20,
             seeds: Sequence[int] = (0,), env: str = "uav", env_kwargs: dict[str, Any] | None = None,
             input_kind: str = "depth", n_boot: int = 10_000, progress: bool = False) -> dict[str, Any]:
    """Evaluate trained runs (greedy) or a baseline on held-out episodes.

    Args:
        runs: run directories (their ``model.pt`` and env configuration are used) or ``.pt`` model files;
            or empty with ``policy``.
        policy: "random" or "servo" to evaluate a baseline instead of runs.
        episodes: episodes per (run or baseline, evaluation seed).
        seeds: evaluation seeds; episode i of seed s uses env seed ``eval_env_seed(s, i)``.
        env: env name for baselines ("uav" or "toy"; runs use their own).
        env_kwargs: env configuration for baselines (runs use their own).
        input_kind: observation kind for baselines.
        n_boot: bootstrap resamples.
        progress: show a progress bar.

    Returns:
        {"pooled": summary over every episode, "per_source": [{"source", "summary"}], "episodes": records}.

    Raises:
        ValueError: if neither or both of ``runs``/``policy`` are given, or a run has no model.
    """
    if bool(runs) == bool(policy):
        raise ValueError("give either run directories or a baseline policy (random/servo), not both/neither")
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if not seeds:
        raise ValueError("seeds must name at least one evaluation seed")
    env_seeds = [eval_env_seed(int(s), i) for s in seeds for i in range(episodes)]
    Built = tuple[Any, Callable[..., int], Callable[[], None]]
    sources: list[tuple[str, Callable[[], Built]]] = []
    for run in runs:
        # a run directory, or a shipped model file (weights/NAME.pt)
        model = Path(run) if Path(run).suffix == ".pt" else Path(run) / "model.pt"
        if not model.is_file():
            raise ValueError(f"run {run} has no trained model: {model} does not exist")
        sources.append((str(run), functools.partial(_build_from_model, model)))
    if policy:
        sources.append((policy, functools.partial(_build_baseline, policy, env, env_kwargs or {}, input_kind,
                                                  int(seeds[0]))))

    all_records: list[dict[str, Any]] = []
    per_source = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(sources) * len(env_seeds), desc="evaluate", unit="ep", dynamic_ncols=True)
    for name, build in sources:
        e, pol, reset = build()
        recs = []
        for s in env_seeds:
            recs += run_episodes(pol, e, [s], reset)
            if bar is not None:
                bar.update(1)
        if hasattr(e, "close"):
            e.close()
        for r in recs:
            r["source"] = name
        per_source.append({"source": name, "summary": summarize(recs, n_boot=n_boot)})
        all_records += recs
    if bar is not None:
        bar.close()
    return {"pooled": summarize(all_records, n_boot=n_boot), "per_source": per_source, "episodes": all_records}

"""Evaluation of trained agents and baselines on held-out episodes, with bootstrap 95% CIs.

Held-out means: evaluation episode i under evaluation seed s resets the env with
``eval_env_seed(s, i)`` (odd), while training only ever uses even seeds (``train_env_seed``), so no
evaluation episode is one the agent trained on. Agents act greedily (no exploration noise).

Metrics per episode: success (info["is_success"]), length, return, collision (outcome "collision" or
"out_of_bounds"), target lost (outcome "lost"). Each metric's mean comes with a percentile bootstrap
95% confidence interval over episodes (10,000 resamples, seeded).

Conditions: ``env_overrides`` (``EnvConfig`` fields, ``--env-set``) are applied on top of each run's own
recorded env config and of a baseline's ``env_kwargs`` alike, and ``wrappers`` (``sim.wrappers``) wrap
every env, so a run and a baseline fly the same condition on the same episodes (``agents/suite.py``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from ldvrl_bench.agents.baselines import BASELINES, make_policy
from ldvrl_bench.runs.config import RunConfig, apply_env_overrides
from ldvrl_bench.runs.model_files import load_model
from ldvrl_bench.runs.rundir import model_file_of
from ldvrl_bench.sim.envs import make_env
from ldvrl_bench.sim.episodes import EpisodePolicy, ObservationPolicy, run_episode
from ldvrl_bench.sim.wrappers import wrap
from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.policy import Policy
from ldvrl_runtime.progress import JobProgress
from ldvrl_runtime.seeds import eval_env_seeds
from ldvrl_runtime.stats import bootstrap_ci

POLICIES = BASELINES


METRICS = ("success_rate", "mean_length", "mean_return", "collision_rate", "lost_rate")


_METRIC_FIELDS = {"success_rate": "success", "mean_length": "length", "mean_return": "return",
                  "collision_rate": "collision", "lost_rate": "lost"}


__all__ = ["METRICS", "POLICIES", "apply_env_overrides", "bootstrap_ci", "evaluate", "model_file_of", "summarize"]


#: (wrapper name, keyword arguments) as ``sim.wrappers.wrap`` takes them.
Wrappers = tuple[tuple[str, dict[str, Any]], ...]


#: An evaluation source: (name, builder of (env, policy)).
Source = tuple[str, Callable[[], tuple[gym.Env[Any, Any], EpisodePolicy]]]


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



def format_ci(summary: dict[str, Any], metric: str = "success_rate", digits: int = 2) -> str:
    """``summary[metric]`` and its 95% CI as ``"0.95 [0.90, 1.00]"`` (the tables' one format)."""
    lo, hi = summary[f"{metric}_ci95"]
    return f"{summary[metric]:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def model_source(model: Path, env_overrides: dict[str, Any] | None = None,
                 wrappers: Wrappers = ()) -> tuple[gym.Env[Any, Any], EpisodePolicy]:
    """The env a model file was trained in (its full recorded config, with ``env_overrides`` set and
    ``wrappers`` around it) and its greedy policy."""
    agent, rec = load_model(model)
    rc = RunConfig.from_dict(rec["run_config"])
    env_kwargs = apply_env_overrides(rc.env, rec.get("env_config") or rc.env_kwargs, env_overrides)
    return wrap(make_env(rc.env, env_kwargs, rc.input_kind), wrappers), agent.policy()


def baseline_source(policy: str, env: str, env_kwargs: dict[str, Any], input_kind: str,
                    seed: int, wrappers: Wrappers = ()) -> tuple[gym.Env[Any, Any], EpisodePolicy]:
    e = wrap(make_env(env, env_kwargs, input_kind), wrappers)
    return e, make_policy(policy, seed=seed, env=e)


def evaluate(runs: Sequence[str | Path] = (), policy: str | None = None, *, episodes: int = 20,
             seeds: Sequence[int] = (0,), env: str = "uav", env_kwargs: dict[str, Any] | None = None,
             input_kind: str = "depth", n_boot: int = 10_000, progress: bool = False,
             policies: Sequence[tuple[str, Policy, FrameSpec]] = (),
             env_overrides: dict[str, Any] | None = None, wrappers: Wrappers = (),
             on_episode: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Evaluate trained runs (greedy) or a baseline on held-out episodes.

    Args:
        runs: run directories (their ``model.pt`` and env configuration are used) or ``.pt`` model files;
            or empty with ``policy``.
        policy: "random" or "servo" to evaluate a baseline instead of runs.
        episodes: episodes per (run or baseline, evaluation seed).
        seeds: evaluation seeds; episode i of seed s uses env seed ``eval_env_seed(s, i)``.
        env: env for baselines (an id or "uav" / "toy"; runs use their own).
        env_kwargs: env configuration for baselines (runs use their own).
        input_kind: observation kind for baselines.
        n_boot: bootstrap resamples.
        progress: show a progress bar.
        policies: (name, policy, frame spec) of runtime ``Policy`` objects (torch ``TorchPolicy``, ONNX
            ``OnnxPolicy``) to fly in ``env`` / ``env_kwargs``, e.g. to compare an exported model with its
            source run on the same episodes.
        env_overrides: ``EnvConfig`` fields set on top of every source's env config (a run's own, or
            ``env_kwargs``), type-checked (``apply_env_overrides``).
        wrappers: sensor wrappers around every source's env (``sim.wrappers.wrap``).
        on_episode: called with each episode's record as it finishes (what an interrupted evaluation keeps).

    Returns:
        {"pooled": summary over every episode, "per_source": [{"source", "summary"}], "episodes": records}.

    Raises:
        ValueError: if neither or both of ``runs``/``policy`` are given, or a run has no model.
    """
    if bool(runs) + bool(policy) + bool(policies) != 1:
        raise ValueError("give either run directories, a baseline policy (random/servo) or runtime policies, "
                         "not several/neither")
    if policy and policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if not seeds:
        raise ValueError("seeds must name at least one evaluation seed")
    env_seeds = eval_env_seeds(seeds, episodes)

    base_kwargs = apply_env_overrides(env, env_kwargs or {}, env_overrides) if (policy or policies) else {}
    sources: list[Source] = []
    for run in runs:
        model = model_file_of(run)
        sources.append((str(run), lambda model=model: model_source(model, env_overrides, wrappers)))  # type: ignore[misc]
    for label, runtime_policy, spec in policies:
        sources.append((label, lambda p=runtime_policy, spec=spec: (  # type: ignore[misc]
            wrap(make_env(env, base_kwargs, spec.input_kind), wrappers), ObservationPolicy(p, spec))))
    if policy:
        first_seed = int(seeds[0])
        sources.append((policy, lambda: baseline_source(policy, env, base_kwargs, input_kind, first_seed,
                                                        wrappers)))

    all_records: list[dict[str, Any]] = []
    per_source = []
    bar = None
    for name, build in sources:
        e, pol = build()
        if progress and bar is None:  # after the first build: a bad override fails before any bar is drawn
            bar = JobProgress("evaluate", len(sources) * len(env_seeds), "episodes")
        recs = []
        try:
            for s in env_seeds:
                pol.reset()
                rec = run_episode(e, pol, s)
                rec.pop("ended")
                recs.append({**rec, "source": name})
                if on_episode is not None:
                    on_episode(recs[-1])
                if bar is not None:
                    bar.update(1)
        finally:
            e.close()
        per_source.append({"source": name, "summary": summarize(recs, n_boot=n_boot)})
        all_records += recs
    if bar is not None:
        bar.close()
    return {"pooled": summarize(all_records, n_boot=n_boot), "per_source": per_source, "episodes": all_records}

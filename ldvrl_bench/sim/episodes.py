"""THE episode runner: evaluation, ``env rollout`` and frame recording all play episodes through
:func:`run_episode`, and every policy they fly is an :class:`EpisodePolicy` (observation -> action id).

A runtime :class:`ldvrl_runtime.policy.Policy` (torch or ONNX, on normalised arrays) becomes one with
:class:`ObservationPolicy`, which applies THE preprocessing (:func:`ldvrl_runtime.frames.obs_to_arrays`).
Numpy only: no torch, no simulator imports.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, SupportsFloat

import numpy as np

from ldvrl_runtime.frames import FrameSpec, obs_to_arrays
from ldvrl_runtime.policy import Policy

Observation = dict[str, np.ndarray]
#: Outcomes that count as a collision in the evaluation metrics.
COLLISION_OUTCOMES = ("collision", "out_of_bounds")


class EpisodeEnv(Protocol):
    """The Gymnasium calls the runner makes."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[Any, dict[str, Any]]: ...

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]: ...


class EpisodePolicy(Protocol):
    """A policy on environment observations; ``reset`` starts a new episode (baselines keep state)."""

    def __call__(self, obs: Observation) -> int: ...

    def reset(self, seed: int | None = None) -> None: ...


class ObservationPolicy:
    """A runtime ``Policy`` (normalised arrays) flown on environment observations.

    Args:
        policy: the torch or ONNX policy.
        spec: the frame spec it reads (picks the observation key and the depth range).
    """

    def __init__(self, policy: Policy, spec: FrameSpec) -> None:
        self.policy = policy
        self.spec = spec

    def q_values_of(self, obs: Observation) -> np.ndarray:
        """The policy's (n_actions,) outputs for one observation."""
        return self.policy.q_values(*obs_to_arrays(obs, self.spec))

    def __call__(self, obs: Observation) -> int:
        return int(self.policy.act(*obs_to_arrays(obs, self.spec)))

    def reset(self, seed: int | None = None) -> None:
        """Stateless: nothing to reset."""


@dataclass
class EpisodeStep:
    """One step as the runner saw it (passed to ``on_step``)."""

    t: int
    action: int
    obs: Observation
    reward: float
    terminated: bool
    truncated: bool
    info: dict[str, Any]


def run_episode(env: EpisodeEnv, policy: Callable[[Observation], int], seed: int, *,
                on_reset: Callable[[Observation], object] | None = None,
                on_step: Callable[[EpisodeStep], bool | None] | None = None) -> dict[str, Any]:
    """Play one episode from ``env.reset(seed=seed)`` (the policy is *not* reset: callers decide).

    Args:
        env: the environment.
        policy: observation -> action id.
        seed: the reset seed.
        on_reset: called with the first observation.
        on_step: called after every step; returning True stops the episode there (recording a fixed
            number of frames).

    Returns:
        {"env_seed", "length", "return", "outcome", "success", "collision", "lost", "ended"}; ``ended`` is
        False only when ``on_step`` stopped the episode before the env ended it.
    """
    obs, info = env.reset(seed=int(seed))
    if on_reset is not None:
        on_reset(obs)
    ret, length = 0.0, 0
    term = trunc = False
    while True:
        action = int(policy(obs))
        obs, r, term, trunc, info = env.step(action)
        ret += float(r)
        length += 1
        stop = on_step is not None and bool(on_step(EpisodeStep(length, action, obs, float(r), bool(term),
                                                                  bool(trunc), info)))
        if term or trunc or stop:
            break
    outcome = str(info.get("outcome", "terminated" if term else "truncated" if trunc else "stopped"))
    return {"env_seed": int(seed), "length": length, "return": ret, "outcome": outcome,
            "success": bool(info.get("is_success", False)), "collision": outcome in COLLISION_OUTCOMES,
            "lost": outcome == "lost", "ended": bool(term or trunc)}


def run_episodes(policy: Callable[[Observation], int], env: EpisodeEnv, env_seeds: Sequence[int],
                 reset: Callable[[], None] | None = None) -> list[dict[str, Any]]:
    """One :func:`run_episode` per env seed, calling ``reset()`` (the policy's) before each."""
    records = []
    for s in env_seeds:
        if reset is not None:
            reset()
        records.append(run_episode(env, policy, int(s)))
    return records

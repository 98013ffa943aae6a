"""DQN (paper 4.2, Algorithm 1), with Double DQN, Huber loss and gradient clipping as options.

Algorithm 1, as run by :func:`ldvrl_bench.agents.training.train`:

1. Q with random weights, target Q' = Q, replay D = [].
2. ``learning_starts`` steps of uniformly random actions fill D (not counted as training episodes).
3. For each training episode ("epoch", see docs/paper-notes.md), for each step: epsilon-greedy action,
   store (s, a, r, s', done), then every ``train_frequency`` steps do ``gradient_steps`` updates:
   sample a batch, y = r + gamma * (1 - done) * max_a' Q'(s', a'), minimise mean (Q(s, a) - y)^2;
   every ``target_update_interval`` training steps copy Q -> Q'.

Options that depart from the paper (all off in the paper preset): Double DQN targets
(y = r + gamma * Q'(s', argmax_a Q(s', a))), Huber loss, gradient-norm clipping, bf16 autocast.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F

from ldvrl_bench.agents.common import (
    PresetConfig,
    autocast,
    batch_to_tensors,
    hard_update,
    make_adam,
    prepare_module,
    to_tensor_frames,
    validate_config,
)
from ldvrl_bench.agents.networks import NetworkConfig, QNetwork, obs_to_arrays
from ldvrl_bench.agents.replay import Batch
from ldvrl_runtime.actions import N_ACTIONS
from ldvrl_runtime.frames import FrameSpec

LOSSES = ("mse", "huber")
DQN_PRESETS = ("paper", "tuned")


@dataclass(frozen=True)
class DQNConfig(PresetConfig):
    """DQN hyperparameters (CleanRL style: one field, one line). Paper values unless noted.

    Attributes:
        preset: name of the preset these values started from ("paper" or "tuned"; informational).
        buffer_size: replay capacity in transitions (paper 4.8: 10,000).
        learning_starts: random-action warm-up steps before training starts (paper 4.8: 1,000).
        batch_size: transitions per update (paper 4.8: 64).
        learning_rate: Adam step size (paper 4.8: 0.005).
        adam_eps: Adam epsilon (not in the paper; torch default).
        gamma: discount factor (not in the paper; 0.99).
        target_update_interval: M, copy Q -> Q' every M training env steps (paper: M not given).
        train_frequency: env steps between update rounds (1 = one update per step, Algorithm 1).
        gradient_steps: updates per round.
        eps_start: epsilon at the first training episode.
        eps_end: final epsilon.
        exploration_fraction: fraction of the training episodes over which epsilon decays linearly.
        double_dqn: Double DQN targets (departure from the paper).
        loss: "mse" (paper) or "huber" (departure).
        max_grad_norm: clip the gradient's global norm to this (None = no clipping, paper).
        timeout_is_terminal: treat a time-limit truncation as terminal (False: bootstrap through it).
        success_is_terminal: stop bootstrapping at a success (the env's 50-step cut-off); False treats
            it like a time limit (the tracking task itself goes on; the streak count is not observed).
        network: encoder and head sizes.
        precision: "fp32" or "bf16" (bf16 autocast of the encoders in the update; heads, weights, Adam fp32).
        channels_last: channels_last memory format for conv layers (same math, faster on CPU).
    """

    ALGO: ClassVar[str] = "DQN"
    PRESETS: ClassVar[tuple[str, ...]] = DQN_PRESETS


    preset: str = "paper"
    buffer_size: int = 10_000
    learning_starts: int = 1_000
    batch_size: int = 64
    learning_rate: float = 5e-3
    adam_eps: float = 1e-8
    gamma: float = 0.99
    target_update_interval: int = 1_000
    train_frequency: int = 1
    gradient_steps: int = 1
    eps_start: float = 1.0
    eps_end: float = 0.05
    exploration_fraction: float = 0.5
    double_dqn: bool = False
    loss: str = "mse"
    max_grad_norm: float | None = None
    timeout_is_terminal: bool = False
    success_is_terminal: bool = True
    network: NetworkConfig = field(default_factory=NetworkConfig)
    precision: str = "fp32"
    channels_last: bool = True

    def __post_init__(self) -> None:
        validate_config(self, "DQNConfig")
        if self.preset not in DQN_PRESETS:
            raise ValueError(f"DQNConfig.preset must be one of {DQN_PRESETS}, got {self.preset!r}")
        if self.loss not in LOSSES:
            raise ValueError(f"DQNConfig.loss must be one of {LOSSES}, got {self.loss!r}")
        if not self.learning_rate > 0:
            raise ValueError(f"DQNConfig.learning_rate must be > 0, got {self.learning_rate!r}")
        if not isinstance(self.target_update_interval, int) or self.target_update_interval < 1:
            raise ValueError(f"DQNConfig.target_update_interval must be an integer >= 1, "
                             f"got {self.target_update_interval!r}")
        for name in ("eps_start", "eps_end"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"DQNConfig.{name} must be in [0, 1], got {getattr(self, name)!r}")
        if not 0.0 < self.exploration_fraction <= 1.0:
            raise ValueError(f"DQNConfig.exploration_fraction must be in (0, 1], "
                             f"got {self.exploration_fraction!r}")
        if not isinstance(self.network, NetworkConfig):
            raise ValueError(f"DQNConfig.network must be a NetworkConfig, got {type(self.network).__name__}")

    @classmethod
    def paper(cls, **overrides: Any) -> DQNConfig:
        """The paper's setting (4.8) with our fills for what it leaves out (gamma, M, epsilon)."""
        return replace(cls(), **overrides)

    @classmethod
    def tuned(cls, **overrides: Any) -> DQNConfig:
        """Our tuned setting: Double DQN, Huber loss, clipping, lower lr, a hidden head layer, bf16 encoders.

        See docs/agents.md for why each value departs from the paper.
        """
        base = cls(preset="tuned", learning_rate=2.5e-4, target_update_interval=500, double_dqn=True,
                   loss="huber", max_grad_norm=10.0, exploration_fraction=0.3, precision="bf16",
                   network=NetworkConfig(head_hidden=(256,)))
        return replace(base, **overrides)



def dqn_targets(rewards: torch.Tensor, terminated: torch.Tensor, next_q_target: torch.Tensor, gamma: float,
                next_q_online: torch.Tensor | None = None) -> torch.Tensor:
    """TD targets of Algorithm 1: y = r + gamma * (1 - done) * Q'(s', a*).

    Args:
        rewards: (B,) rewards.
        terminated: (B,) 1.0 where s' is terminal.
        next_q_target: (B, A) target-network Q-values of s'.
        gamma: discount.
        next_q_online: (B, A) online Q-values of s'; if given, a* = argmax of these (Double DQN), else
            a* = argmax of ``next_q_target`` (the paper's max).

    Returns:
        (B,) float32 targets.
    """
    if next_q_online is None:
        best = next_q_target.max(dim=1).values
    else:
        best = next_q_target.gather(1, next_q_online.argmax(dim=1, keepdim=True)).squeeze(1)
    return rewards.float() + gamma * (1.0 - terminated.float()) * best.float()


def linear_epsilon(config: DQNConfig, episode: int, total_episodes: int) -> float:
    """Epsilon of training episode ``episode`` (0-based): linear from eps_start to eps_end."""
    duration = max(1.0, config.exploration_fraction * total_episodes)
    frac = min(1.0, episode / duration)
    return float(config.eps_start + frac * (config.eps_end - config.eps_start))


class DQNAgent:
    """Q-network, target network and Adam; ``update`` is one step of Algorithm 1's inner loop.

    Args:
        config: hyperparameters.
        spec: the observation frames the networks read.
        n_actions: size of the discrete action space (paper: 8).
        fused_adam: use the fused Adam kernel (same math; False only for speed comparisons).
    """

    algo = "dqn"

    def __init__(self, config: DQNConfig, spec: FrameSpec, n_actions: int = N_ACTIONS,
                 fused_adam: bool = True) -> None:
        self.config = config
        self.spec = spec
        self.n_actions = n_actions
        self.q = prepare_module(QNetwork(spec, config.network, n_actions), config.channels_last)
        self.target_q = copy.deepcopy(self.q)
        self.target_q.requires_grad_(False)
        self.optimizer = make_adam(self.q.parameters(), config.learning_rate, config.adam_eps, fused_adam)
        self.n_updates = 0
        self.n_target_syncs = 0

    # --------------------------------------------------------------------------------------- acting

    @torch.no_grad()
    def q_values(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Q-values (n_actions,) of one environment observation (fp32 forward)."""
        frames, bbox = obs_to_arrays(obs, self.spec)
        f = to_tensor_frames(frames[None], self.config.channels_last)
        return self.q(f, torch.from_numpy(bbox[None]))[0].numpy()

    def greedy_action(self, obs: dict[str, np.ndarray]) -> int:
        """argmax_a Q(obs, a)."""
        return int(np.argmax(self.q_values(obs)))

    def act(self, obs: dict[str, np.ndarray], rng: np.random.Generator, epsilon: float) -> tuple[int, int]:
        """Epsilon-greedy action. Returns (action for the env, action to store in the replay)."""
        if rng.random() < epsilon:
            a = int(rng.integers(self.n_actions))
        else:
            a = self.greedy_action(obs)
        return a, a

    def random_action(self, rng: np.random.Generator) -> tuple[int, int]:
        """A uniformly random action (warm-up). Returns (env action, stored action)."""
        a = int(rng.integers(self.n_actions))
        return a, a

    def policy(self) -> Any:
        """A greedy policy callable ``policy(obs) -> int`` (for evaluation)."""
        return self.greedy_action

    # ------------------------------------------------------------------------------------- learning

    def update(self, batch: Batch) -> dict[str, float]:
        """One gradient step on ``batch``; returns {"loss", "q_mean"}."""
        cfg = self.config
        t = batch_to_tensors(batch, cfg.channels_last)
        with torch.no_grad(), autocast(cfg.precision):
            next_q_target = self.target_q(t["next_frames"], t["next_bbox"]).float()
            next_q_online = self.q(t["next_frames"], t["next_bbox"]).float() if cfg.double_dqn else None
        y = dqn_targets(t["rewards"], t["terminated"], next_q_target, cfg.gamma, next_q_online)
        with autocast(cfg.precision):
            q_all = self.q(t["frames"], t["bbox"]).float()
        q_sa = q_all.gather(1, t["actions"].long().unsqueeze(1)).squeeze(1)
        loss = F.mse_loss(q_sa, y) if cfg.loss == "mse" else F.smooth_l1_loss(q_sa, y)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(self.q.parameters(), cfg.max_grad_norm)
        self.optimizer.step()
        self.n_updates += 1
        return {"loss": float(loss.detach()), "q_mean": float(q_sa.detach().mean())}

    def on_train_step(self, train_step: int) -> None:
        """Called after every training env step (1-based count): copies Q -> Q' every M steps."""
        if train_step % self.config.target_update_interval == 0:
            hard_update(self.target_q, self.q)
            self.n_target_syncs += 1

    # ------------------------------------------------------------------------------ persistence

    def state_dict(self) -> dict[str, Any]:
        return {"q": self.q.state_dict(), "target_q": self.target_q.state_dict(),
                "optimizer": self.optimizer.state_dict(), "n_updates": self.n_updates,
                "n_target_syncs": self.n_target_syncs}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.q.load_state_dict(state["q"])
        self.target_q.load_state_dict(state["target_q"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.n_updates = int(state["n_updates"])
        self.n_target_syncs = int(state["n_target_syncs"])

    def policy_state_dict(self) -> dict[str, Any]:
        """What a deployed policy needs: the online Q-network's weights."""
        return {"q": self.q.state_dict()}

    def load_policy_state_dict(self, state: dict[str, Any]) -> None:
        self.q.load_state_dict(state["q"])

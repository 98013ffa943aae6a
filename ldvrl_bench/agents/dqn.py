"""DQN (paper 4.2, Algorithm 1), with Double DQN, Huber loss and gradient clipping as options.

Algorithm 1, as run by :func:`ldvrl_bench.training.loop.train`:

1. Q with random weights, target Q' = Q, replay D = [].
2. ``learning_starts`` steps of uniformly random actions fill D (not counted as training episodes).
3. For each training episode ("epoch", see docs/paper-notes.md), for each step: epsilon-greedy action
   (ours: the paper names epsilon-greedy only for the warm-up and no schedule for training),
   store (s, a, r, s', done), then every ``train_frequency`` steps do ``gradient_steps`` updates:
   sample a batch, y = r + gamma * (1 - done) * max_a' Q'(s', a'), minimise mean (Q(s, a) - y)^2;
   every ``target_update_interval`` training steps copy Q -> Q'.

Options that depart from the paper (all off in the paper preset): Double DQN targets
(y = r + gamma * Q'(s', argmax_a Q(s', a))), Huber loss, gradient-norm clipping, bf16 autocast.
Off in both presets (candidates, kept only if the ablation shows they help): n-step returns
(y = r_t + ... + gamma^(k-1) r_{t+k-1} + gamma^k (1 - done) Q'(s_{t+k}, a*), k <= n; the replay sums them,
:mod:`ldvrl_bench.agents.replay`) and a dueling Q head (:class:`ldvrl_bench.agents.networks.QNetwork`).
With both off, training is bit-identical to the code before they existed (``tests/agents/test_dqn_options.py``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F

from ldvrl_bench.agents.common import (
    OffPolicyConfig,
    autocast,
    batch_to_tensors,
    hard_update,
    make_adam,
    prepare_module,
)
from ldvrl_bench.agents.networks import ENSEMBLE_RULES, NetworkConfig, QEnsemble, QFunction, QNetwork
from ldvrl_bench.agents.replay import Batch
from ldvrl_bench.agents.torch_policy import GreedyActing, TorchPolicy
from ldvrl_runtime.actions import N_ACTIONS
from ldvrl_runtime.frames import FrameSpec

LOSSES = ("mse", "huber")
DQN_PRESETS = ("paper", "tuned")


@dataclass(frozen=True)
class DQNConfig(OffPolicyConfig):
    """DQN hyperparameters: the shared off-policy fields (:class:`OffPolicyConfig`) plus these.
    Paper values unless noted."""

    ALGO: ClassVar[str] = "DQN"
    PRESETS: ClassVar[tuple[str, ...]] = DQN_PRESETS

    learning_rate: float = 5e-3
    """Adam step size (paper 4.8: 0.005)"""
    target_update_interval: int = 1_000
    """M: copy Q -> Q' every M training env steps (paper: M not given)"""
    eps_start: float = 1.0
    """epsilon at the first training episode"""
    eps_end: float = 0.05
    """final epsilon"""
    exploration_fraction: float = 0.5
    """fraction of the training episodes over which epsilon decays linearly"""
    double_dqn: bool = False
    """Double DQN targets (departure from the paper)"""
    loss: str = "mse"
    """TD loss: "mse" (paper) or "huber" (departure)"""
    n_step: int = 1
    """n-step returns: bootstrap after n rewards (1 = Algorithm 1's one-step target; departure when > 1;
    the sum stops early at a terminal or the episode's end)"""
    dueling: bool = False
    """dueling Q head, Q = V(s) + A(s, a) - mean_a A (departure; False = the paper's single linear head)"""
    mirror_symmetric: bool = False
    """Q(s, a) averaged with Q(mirrored s, mirrored a): frames flipped left-right, box mirrored, right and
    left swapped (departure; no new weights, twice the forward cost; `weights mirror-symmetrise` sets it
    on a trained model)"""
    ensemble_members: int = 1
    """Q-networks that act together as the policy, by ``ensemble_rule`` (departure; > 1 only in a model file
    `weights ensemble` builds from separately trained runs: training trains one network)"""
    ensemble_rule: str = "mean"
    """how an ensemble's members act together: "mean" (the mean Q-value), "vote" (the action most members
    rank first, ties by the mean Q) or "cautious" (the vote, but Hover wherever any member ranks it first);
    unused with one member"""
    ensemble_mirror: bool = False
    """each ensemble member also votes on the left-right mirrored observation, its Q-values read back through
    the mirror table (departure; an exactly mirror-symmetric policy of twice the voters, twice the forward
    cost; `weights ensemble --mirror` sets it); unused with one member"""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.loss not in LOSSES:
            raise ValueError(f"DQNConfig.loss must be one of {LOSSES}, got {self.loss!r}")
        if not isinstance(self.n_step, int) or isinstance(self.n_step, bool) or self.n_step < 1:
            raise ValueError(f"DQNConfig.n_step must be an integer >= 1, got {self.n_step!r}")
        for flag in ("dueling", "mirror_symmetric", "ensemble_mirror"):
            if not isinstance(getattr(self, flag), bool):
                raise ValueError(f"DQNConfig.{flag} must be true or false, got {getattr(self, flag)!r}")
        if not isinstance(self.ensemble_members, int) or isinstance(self.ensemble_members, bool) \
                or self.ensemble_members < 1:
            raise ValueError(f"DQNConfig.ensemble_members must be an integer >= 1, got {self.ensemble_members!r}")
        if self.ensemble_rule not in ENSEMBLE_RULES:
            raise ValueError(f"DQNConfig.ensemble_rule must be one of {ENSEMBLE_RULES}, got {self.ensemble_rule!r}")
        self.check_positive("learning_rate")
        if not isinstance(self.target_update_interval, int) or self.target_update_interval < 1:
            raise ValueError(f"DQNConfig.target_update_interval must be an integer >= 1, "
                             f"got {self.target_update_interval!r}")
        for name in ("eps_start", "eps_end"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"DQNConfig.{name} must be in [0, 1], got {getattr(self, name)!r}")
        if not 0.0 < self.exploration_fraction <= 1.0:
            raise ValueError(f"DQNConfig.exploration_fraction must be in (0, 1], "
                             f"got {self.exploration_fraction!r}")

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



def dqn_targets(rewards: torch.Tensor, terminated: torch.Tensor, next_q_target: torch.Tensor,
                gamma: float | torch.Tensor, next_q_online: torch.Tensor | None = None) -> torch.Tensor:
    """TD targets of Algorithm 1: y = r + gamma * (1 - done) * Q'(s', a*).

    Args:
        rewards: (B,) rewards (n-step: the discounted k-step sums).
        terminated: (B,) 1.0 where s' is terminal.
        next_q_target: (B, A) target-network Q-values of s'.
        gamma: discount; a (B,) tensor of per-transition discounts gamma^k for n-step returns.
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


class DQNAgent(GreedyActing):
    """Q-network, target network and Adam; ``update`` is one step of Algorithm 1's inner loop.

    Args:
        config: hyperparameters.
        spec: the observation frames the networks read.
        n_actions: size of the discrete action space (paper: 8).
        fused_adam: use the fused Adam kernel (same math; False only for speed comparisons).
    """

    algo: ClassVar[str] = "dqn"
    #: what :meth:`exploration` returns (the episodes.csv column)
    exploration_name: ClassVar[str] = "epsilon"
    #: shape of a stored action (an id)
    action_shape: ClassVar[tuple[int, ...]] = ()

    def __init__(self, config: DQNConfig, spec: FrameSpec, n_actions: int = N_ACTIONS,
                 fused_adam: bool = True) -> None:
        self.config = config
        self.spec = spec
        self.n_actions = n_actions
        def q_network() -> QNetwork:
            return QNetwork(spec, config.network, n_actions, dueling=config.dueling,
                            mirror_symmetric=config.mirror_symmetric)

        q: QFunction = (q_network() if config.ensemble_members == 1
                        else QEnsemble([q_network() for _ in range(config.ensemble_members)], config.ensemble_rule,
                                       mirror=config.ensemble_mirror))
        self.q = prepare_module(q, config.channels_last)
        self.target_q = copy.deepcopy(self.q)
        self.target_q.requires_grad_(False)
        self.optimizer = make_adam(self.q.parameters(), config.learning_rate, config.adam_eps, fused_adam)
        self.n_updates = 0
        self.n_target_syncs = 0

    # --------------------------------------------------------------------------------------- acting

    def as_policy(self) -> TorchPolicy:
        """The online Q-network behind the runtime ``Policy`` interface (normalised arrays in)."""
        return TorchPolicy(self.q, self.n_actions, self.config.channels_last)

    def q_values(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """Q-values (n_actions,) of one environment observation (fp32 forward)."""
        return self.outputs(obs)

    def exploration(self, episode: int, total_episodes: int) -> float:
        """Epsilon of training episode ``episode`` (0-based) of ``total_episodes``."""
        return linear_epsilon(self.config, episode, total_episodes)

    def act(self, obs: dict[str, np.ndarray], rng: np.random.Generator, exploration: float) -> tuple[int, int]:
        """Epsilon-greedy action (``exploration`` = epsilon). Returns (action for the env, action to store)."""
        if rng.random() < exploration:
            a = int(rng.integers(self.n_actions))
        else:
            a = self.greedy_action(obs)
        return a, a

    def random_action(self, rng: np.random.Generator) -> tuple[int, int]:
        """A uniformly random action (warm-up). Returns (env action, stored action)."""
        a = int(rng.integers(self.n_actions))
        return a, a

    # ------------------------------------------------------------------------------------- learning

    def update(self, batch: Batch) -> dict[str, float]:
        """One gradient step on ``batch``; returns {"loss", "q_mean"}.

        Raises:
            ValueError: an n-step config given one-step batches, or the reverse (a replay built without
                this config's ``n_step``).
        """
        cfg = self.config
        if (batch.discounts is not None) != (cfg.n_step > 1):
            raise ValueError(f"DQNConfig.n_step={cfg.n_step} but the batch is "
                             f"{'n-step' if batch.discounts is not None else 'one-step'}: build the replay with "
                             f"ReplayBuffer(..., n_step={cfg.n_step}, gamma={cfg.gamma})")
        t = batch_to_tensors(batch, cfg.channels_last)
        with torch.no_grad(), autocast(cfg.precision):
            next_q_target = self.target_q(t["next_frames"], t["next_bbox"]).float()
            next_q_online = self.q(t["next_frames"], t["next_bbox"]).float() if cfg.double_dqn else None
        # n-step batches carry their own gamma^k; one-step ones use gamma (the exact same arithmetic as before)
        gamma: float | torch.Tensor = cfg.gamma if batch.discounts is None else torch.from_numpy(batch.discounts)
        y = dqn_targets(t["rewards"], t["terminated"], next_q_target, gamma, next_q_online)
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

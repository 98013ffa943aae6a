"""DDPG (paper 4.4, Algorithm 2) on the paper's 8 discrete actions (paper 4.5).

The actor emits 8 scores in [-1, 1] (tanh); the executed action is their argmax. Exploration adds
Gaussian noise to the scores and clips to the action bounds [-1, 1] (Algorithm 2:
a = clip(mu(s) + eps, a_low, a_high)). The *noisy score vector* is what the replay stores and the
critic Q(s, a) sees, so the critic is a function of exactly the quantity the actor outputs; the
environment only ever sees its argmax.

Target networks use the soft update theta' <- tau * theta + (1 - tau) * theta' (paper Eq. 7). The paper
calls tau "a small number that is close to 1 (e.g., 0.99)": with the printed rule that would make the
targets almost copies of the online networks (no target smoothing). We read 0.99 as the Polyak
coefficient of the target (rho = 1 - tau), i.e. tau = 0.01; ``tau=0.99`` gives the literal reading.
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
    make_adam,
    prepare_module,
    soft_update,
)
from ldvrl_bench.agents.networks import Critic, DeterministicActor, NetworkConfig
from ldvrl_bench.agents.replay import Batch
from ldvrl_bench.agents.torch_policy import GreedyActing, TorchPolicy
from ldvrl_runtime.actions import N_ACTIONS
from ldvrl_runtime.frames import FrameSpec

DDPG_PRESETS = ("paper", "tuned")


@dataclass(frozen=True)
class DDPGConfig(OffPolicyConfig):
    """DDPG hyperparameters: the shared off-policy fields (:class:`OffPolicyConfig`) plus these.
    Paper values unless noted."""

    ALGO: ClassVar[str] = "DDPG"
    PRESETS: ClassVar[tuple[str, ...]] = DDPG_PRESETS

    actor_lr: float = 5e-3
    """actor Adam step size (paper 4.8: 0.005 for "the training optimizer")"""
    critic_lr: float = 5e-3
    """critic Adam step size (paper 4.8: 0.005)"""
    tau: float = 0.01
    """soft-update rate, theta' <- tau*theta + (1-tau)*theta' (0.01 = our reading of the paper's "0.99";
    0.99 = the literal reading)"""
    exploration_noise: float = 0.2
    """std of the Gaussian noise added to the actor's scores (not in the paper); episodes.csv column
    ``noise_std``"""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_positive("actor_lr", "critic_lr")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"DDPGConfig.tau must be in (0, 1], got {self.tau!r}")
        if not self.exploration_noise >= 0:
            raise ValueError(f"DDPGConfig.exploration_noise must be >= 0, got {self.exploration_noise!r}")

    @classmethod
    def paper(cls, **overrides: Any) -> DDPGConfig:
        """The paper's setting with our fills (gamma, tau reading, noise)."""
        return replace(cls(), **overrides)

    @classmethod
    def tuned(cls, **overrides: Any) -> DDPGConfig:
        """Common DDPG practice: lower learning rates (actor 1e-4, critic 1e-3), tau 0.005, clipping, a hidden
        head layer and bf16 encoders (as in the tuned DQN)."""
        base = cls(preset="tuned", actor_lr=1e-4, critic_lr=1e-3, tau=0.005, max_grad_norm=10.0,
                   precision="bf16", network=NetworkConfig(head_hidden=(256,)))
        return replace(base, **overrides)



def ddpg_targets(rewards: torch.Tensor, terminated: torch.Tensor, next_q: torch.Tensor,
                 gamma: float) -> torch.Tensor:
    """Algorithm 2's critic target y = r + gamma * (1 - done) * Q'(s', mu'(s'))."""
    return rewards.float() + gamma * (1.0 - terminated.float()) * next_q.float()


class DDPGAgent(GreedyActing):
    """Actor, critic, their soft-updated targets and two Adam optimisers.

    Args:
        config: hyperparameters.
        spec: the observation frames the networks read.
        n_actions: number of discrete actions = size of the actor's score vector.
        fused_adam: use the fused Adam kernel (same math; False only for speed comparisons).
    """

    algo: ClassVar[str] = "ddpg"
    #: what :meth:`exploration` returns (the episodes.csv column; not an epsilon)
    exploration_name: ClassVar[str] = "noise_std"

    def __init__(self, config: DDPGConfig, spec: FrameSpec, n_actions: int = N_ACTIONS,
                 fused_adam: bool = True) -> None:
        self.config = config
        self.spec = spec
        self.n_actions = n_actions
        #: shape of a stored action (the noisy score vector)
        self.action_shape: tuple[int, ...] = (n_actions,)
        self.actor = prepare_module(DeterministicActor(spec, config.network, n_actions), config.channels_last)
        self.critic = prepare_module(Critic(spec, config.network, n_actions), config.channels_last)
        self.target_actor = copy.deepcopy(self.actor).requires_grad_(False)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_optimizer = make_adam(self.actor.parameters(), config.actor_lr, config.adam_eps, fused_adam)
        self.critic_optimizer = make_adam(self.critic.parameters(), config.critic_lr, config.adam_eps, fused_adam)
        self.n_updates = 0

    # --------------------------------------------------------------------------------------- acting

    def as_policy(self) -> TorchPolicy:
        """The actor behind the runtime ``Policy`` interface: its scores stand in for Q-values (argmax acts)."""
        return TorchPolicy(self.actor, self.n_actions, self.config.channels_last)

    def scores(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The actor's 8 scores of one environment observation (fp32 forward)."""
        return self.outputs(obs)

    def exploration(self, episode: int, total_episodes: int) -> float:
        """The exploration noise std (constant over episodes)."""
        return self.config.exploration_noise

    def act(self, obs: dict[str, np.ndarray], rng: np.random.Generator,
            exploration: float | None = None) -> tuple[int, np.ndarray]:
        """Noisy action: scores + N(0, exploration), clipped to [-1, 1] (``exploration`` = noise std, default
        the config's). Returns (argmax, stored scores)."""
        std = self.config.exploration_noise if exploration is None else exploration
        a = self.scores(obs) + rng.normal(0.0, std, size=self.n_actions).astype(np.float32)
        a = np.clip(a, -1.0, 1.0).astype(np.float32)
        return int(np.argmax(a)), a

    def random_action(self, rng: np.random.Generator) -> tuple[int, np.ndarray]:
        """Warm-up: uniform scores in [-1, 1]^8 (so the executed argmax is uniform)."""
        a = rng.uniform(-1.0, 1.0, size=self.n_actions).astype(np.float32)
        return int(np.argmax(a)), a

    # ------------------------------------------------------------------------------------- learning

    def update(self, batch: Batch) -> dict[str, float]:
        """One critic step and one actor step on ``batch``, then the soft target updates."""
        cfg = self.config
        t = batch_to_tensors(batch, cfg.channels_last)
        with torch.no_grad(), autocast(cfg.precision):
            next_a = self.target_actor(t["next_frames"], t["next_bbox"])
            next_q = self.target_critic(t["next_frames"], t["next_bbox"], next_a).float()
        y = ddpg_targets(t["rewards"], t["terminated"], next_q, cfg.gamma)
        with autocast(cfg.precision):
            q = self.critic(t["frames"], t["bbox"], t["actions"]).float()
        critic_loss = F.mse_loss(q, y)
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        if cfg.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(self.critic.parameters(), cfg.max_grad_norm)
        self.critic_optimizer.step()

        self.critic.requires_grad_(False)  # the actor step needs dQ/da only, not critic weight grads
        with autocast(cfg.precision):
            actor_loss = -self.critic(t["frames"], t["bbox"], self.actor(t["frames"], t["bbox"])).float().mean()
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.critic.requires_grad_(True)
        if cfg.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(self.actor.parameters(), cfg.max_grad_norm)
        self.actor_optimizer.step()

        soft_update(self.target_actor, self.actor, cfg.tau)
        soft_update(self.target_critic, self.critic, cfg.tau)
        self.n_updates += 1
        return {"loss": float(critic_loss.detach()), "actor_loss": float(actor_loss.detach()),
                "q_mean": float(q.detach().mean())}

    def on_train_step(self, train_step: int) -> None:
        """DDPG's targets are soft-updated inside ``update``; nothing to do per env step."""

    # ------------------------------------------------------------------------------ persistence

    def state_dict(self) -> dict[str, Any]:
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "target_actor": self.target_actor.state_dict(),
                "target_critic": self.target_critic.state_dict(),
                "actor_optimizer": self.actor_optimizer.state_dict(),
                "critic_optimizer": self.critic_optimizer.state_dict(), "n_updates": self.n_updates}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name in ("actor", "critic", "target_actor", "target_critic", "actor_optimizer",
                     "critic_optimizer"):
            getattr(self, name).load_state_dict(state[name])
        self.n_updates = int(state["n_updates"])

    def policy_state_dict(self) -> dict[str, Any]:
        return {"actor": self.actor.state_dict()}

    def load_policy_state_dict(self, state: dict[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])

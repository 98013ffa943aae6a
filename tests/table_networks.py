"""Networks whose outputs are known in closed form, to put inside the real agents and check their ``update`` by hand.

Each "state" of a hand-made batch is a frame stack filled with its integer id; the networks read that id from
pixel (0, 0) of the first channel and look their output up (or compute it) from per-state parameters. The agents'
own ``update`` then runs unchanged: only the networks and (where the test needs an exact step) the optimisers are
swapped.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ldvrl_bench.agents.replay import Batch


def state_ids(frames: torch.Tensor) -> torch.Tensor:
    return frames[:, 0, 0, 0].round().long()


class TableQ(nn.Module):
    """Q(s, .) = table[s] (a DQN Q-network)."""

    def __init__(self, table: list[list[float]]) -> None:
        super().__init__()
        self.table = nn.Parameter(torch.tensor(table, dtype=torch.float32))

    def forward(self, frames: torch.Tensor, bbox: torch.Tensor) -> torch.Tensor:
        return self.table[state_ids(frames)]


class TableActor(nn.Module):
    """mu(s) = scores[s] (a DDPG actor, without the tanh so that a gradient step is exact by hand)."""

    def __init__(self, scores: list[list[float]]) -> None:
        super().__init__()
        self.scores = nn.Parameter(torch.tensor(scores, dtype=torch.float32))

    def forward(self, frames: torch.Tensor, bbox: torch.Tensor) -> torch.Tensor:
        return self.scores[state_ids(frames)]


class QuadraticCritic(nn.Module):
    """Q(s, a) = b + w[s] . a - k * |a - m[s]|^2: linear in a (k = 0) or a bowl with its top at m[s] (k > 0)."""

    def __init__(self, w: list[list[float]], m: list[list[float]], k: float, b: float) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.tensor(w, dtype=torch.float32))
        self.m = nn.Parameter(torch.tensor(m, dtype=torch.float32))
        self.k = nn.Parameter(torch.tensor(float(k)))
        self.b = nn.Parameter(torch.tensor(float(b)))

    def forward(self, frames: torch.Tensor, bbox: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        s = state_ids(frames)
        return self.b + (self.w[s] * a).sum(1) - self.k * ((a - self.m[s]) ** 2).sum(1)


def frames_of(ids: list[int]) -> np.ndarray:
    """(B, 2, 4, 4) frame stacks filled with each state's id."""
    return np.stack([np.full((2, 4, 4), float(i), np.float32) for i in ids])


def hand_batch(states: list[int], actions: np.ndarray, rewards: list[float], terminated: list[float],
               next_states: list[int]) -> Batch:
    n = len(states)
    return Batch(frames=frames_of(states), bbox=np.zeros((n, 4), np.float32), actions=actions,
                 rewards=np.asarray(rewards, np.float32), terminated=np.asarray(terminated, np.float32),
                 next_frames=frames_of(next_states), next_bbox=np.zeros((n, 4), np.float32),
                 indices=np.arange(n, dtype=np.int64))


def constant_q_model(path, q_values, *, seed: int, spec):
    """A tiny DQN model file whose every weight is 0 and whose last bias is ``q_values``: Q(s, .) = q_values for
    any s (the run seed only names the file's run, as a member of an ensemble needs)."""
    from ldvrl_bench.agents.dqn import DQNAgent, DQNConfig
    from ldvrl_bench.agents.networks import NetworkConfig
    from ldvrl_bench.runs.config import RunConfig
    from ldvrl_bench.runs.model_files import save_model

    agent = DQNAgent(DQNConfig(network=NetworkConfig(fc_dims=(8,))), spec)
    with torch.no_grad():
        params = list(agent.q.parameters())
        for p in params:
            p.zero_()
        params[-1].copy_(torch.tensor(q_values))
    save_model(path, agent, RunConfig(env="toy", seed=seed), spec, episode=100 + seed)
    return path

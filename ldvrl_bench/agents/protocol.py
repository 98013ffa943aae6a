"""The ``Agent`` protocol: what the training loop, the model files and evaluation ask of an algorithm.

DQN (:class:`ldvrl_bench.agents.dqn.DQNAgent`) and DDPG (:class:`ldvrl_bench.agents.ddpg.DDPGAgent`)
implement it; the loop never asks which one it has. A new off-policy algorithm joins by implementing
these members and adding itself to ``model_io.ALGORITHMS``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar, Protocol

import numpy as np

from ldvrl_bench.agents.replay import Batch
from ldvrl_runtime.frames import FrameSpec

if TYPE_CHECKING:
    from ldvrl_bench.agents.common import OffPolicyConfig
    from ldvrl_bench.agents.torch_policy import TorchPolicy
    from ldvrl_bench.sim.episodes import ObservationPolicy

Observation = dict[str, np.ndarray]
#: What the replay stores for an action: an id (DQN) or a float vector (DDPG's noisy scores).
StoredAction = Any


class Agent(Protocol):
    """An off-policy agent as the training loop drives it."""

    algo: ClassVar[str]
    """the model file's ``algo``: "dqn" or "ddpg"."""
    exploration_name: ClassVar[str]
    """name of the exploration value (the episodes.csv column): "epsilon" or "noise_std"."""

    @property
    def config(self) -> OffPolicyConfig: ...

    @property
    def spec(self) -> FrameSpec: ...

    @property
    def n_actions(self) -> int: ...

    @property
    def action_shape(self) -> tuple[int, ...]:
        """Shape of a stored action: () for an id, (k,) for a vector."""
        ...

    def exploration(self, episode: int, total_episodes: int) -> float:
        """The exploration value of training episode ``episode`` (0-based): epsilon, noise std ..."""
        ...

    def act(self, obs: Observation, rng: np.random.Generator, exploration: float) -> tuple[int, StoredAction]:
        """An exploring action: (action for the env, action to store in the replay)."""
        ...

    def random_action(self, rng: np.random.Generator) -> tuple[int, StoredAction]:
        """A uniformly random action for the warm-up: (env action, stored action)."""
        ...

    def update(self, batch: Batch) -> dict[str, float]:
        """One update on ``batch``; returns at least {"loss", "q_mean"}."""
        ...

    def on_train_step(self, train_step: int) -> None:
        """Called after every training env step (1-based count), e.g. for hard target copies."""
        ...

    def greedy_action(self, obs: Observation) -> int: ...

    def policy(self) -> ObservationPolicy:
        """The greedy policy on environment observations."""
        ...

    def as_policy(self) -> TorchPolicy:
        """The greedy network as a runtime ``Policy`` (normalised arrays)."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """Everything training needs to continue (networks, targets, optimisers, counters)."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...

    def policy_state_dict(self) -> dict[str, Any]:
        """What a deployed policy needs (the model file's ``policy``)."""
        ...

    def load_policy_state_dict(self, state: dict[str, Any]) -> None: ...

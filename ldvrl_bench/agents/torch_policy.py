"""The torch networks behind the runtime's ``Policy`` interface, so evaluation and benchmarks can swap a
torch policy for an ONNX one (:class:`ldvrl_runtime.policy.Policy`: normalised arrays in, action out)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ldvrl_bench.agents.common import to_tensor_frames
from ldvrl_bench.sim.episodes import Observation, ObservationPolicy
from ldvrl_runtime.frames import FrameSpec


class TorchPolicy:
    """A network ``(frames (B, C, H, W), bbox (B, 4)) -> (B, n_actions)`` as a runtime ``Policy``.

    For DQN the outputs are Q-values; for DDPG they are the actor's scores (the executed action is their
    argmax either way). Forward passes run in fp32 without autograd.

    Args:
        network: the Q-network or actor.
        n_actions: size of its output.
        channels_last: feed frames in channels_last memory format (as the network was prepared).
    """

    def __init__(self, network: nn.Module, n_actions: int, channels_last: bool = False) -> None:
        self.network = network
        self._n_actions = int(n_actions)
        self.channels_last = channels_last

    @property
    def n_actions(self) -> int:
        return self._n_actions

    @torch.no_grad()
    def q_values(self, frames: np.ndarray, bbox: np.ndarray) -> np.ndarray:
        """(n_actions,) float32 outputs for one normalised observation (frames (C, H, W), bbox (4,))."""
        f = to_tensor_frames(np.asarray(frames, dtype=np.float32)[None], self.channels_last)
        b = torch.from_numpy(np.asarray(bbox, dtype=np.float32)[None])
        out: np.ndarray = self.network(f, b)[0].float().numpy()
        return out

    def act(self, frames: np.ndarray, bbox: np.ndarray) -> int:
        """The greedy action: argmax of :meth:`q_values` (ties: the lowest id)."""
        return int(np.argmax(self.q_values(frames, bbox)))


class GreedyActing:
    """Greedy acting shared by the torch agents: subclasses say which network acts (:meth:`as_policy`)."""

    spec: FrameSpec

    def as_policy(self) -> TorchPolicy:
        """The acting network as a runtime ``Policy`` (normalised arrays in)."""
        raise NotImplementedError

    def policy(self) -> ObservationPolicy:
        """The greedy policy on environment observations (for evaluation): ``policy(obs) -> int``."""
        return ObservationPolicy(self.as_policy(), self.spec)

    def outputs(self, obs: Observation) -> np.ndarray:
        """The acting network's (n_actions,) outputs for one environment observation (fp32 forward)."""
        return self.policy().q_values_of(obs)

    def greedy_action(self, obs: Observation) -> int:
        """argmax of :meth:`outputs` (ties: the lowest id)."""
        return self.policy()(obs)

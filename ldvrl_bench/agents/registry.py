"""The algorithm registry: each algorithm's name, config class and agent class.

A new off-policy algorithm joins by implementing :class:`ldvrl_bench.agents.protocol.Agent` and adding
itself to :data:`ALGORITHMS`; everything else (the loop, model files, evaluation) finds it here.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ldvrl_bench.agents.ddpg import DDPGAgent, DDPGConfig
from ldvrl_bench.agents.dqn import DQNAgent, DQNConfig
from ldvrl_bench.agents.protocol import Agent
from ldvrl_runtime.frames import FrameSpec

if TYPE_CHECKING:  # training imports this module
    pass


AgentConfig = DQNConfig | DDPGConfig


#: algorithm name -> (config class, agent class)
ALGORITHMS: dict[str, tuple[type[DQNConfig] | type[DDPGConfig], type[DQNAgent] | type[DDPGAgent]]] = {
    "dqn": (DQNConfig, DQNAgent), "ddpg": (DDPGConfig, DDPGAgent)}


ALGOS = tuple(ALGORITHMS)


def agent_config_from_dict(algo: str, d: dict[str, Any]) -> AgentConfig:
    """The agent config of ``algo`` from its dict form (THE config rule)."""
    if algo not in ALGORITHMS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    return ALGORITHMS[algo][0].from_dict(d)


def make_agent(algo: str, config: AgentConfig, spec: FrameSpec) -> Agent:
    """A fresh agent of ``algo`` with ``config`` for observations of ``spec``."""
    if algo not in ALGORITHMS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    cfg_cls, agent_cls = ALGORITHMS[algo]
    if type(config) is not cfg_cls:
        raise ValueError(f"algo {algo!r} needs a {cfg_cls.__name__}, got {type(config).__name__}")
    agent: Agent = agent_cls(config, spec)  # type: ignore[arg-type]
    return agent

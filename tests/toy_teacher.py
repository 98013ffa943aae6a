"""A tiny cautious mirrored Q-ensemble on the toy task (the shipped model's rule at toy size): the teacher of the
distillation tests (tests/conftest.py's folder is on sys.path)."""

from pathlib import Path

import torch

from ldvrl_bench.agents.dqn import DQNAgent, DQNConfig
from ldvrl_bench.agents.networks import NetworkConfig
from ldvrl_bench.models.derive import ensemble_models
from ldvrl_bench.runs.config import RunConfig
from ldvrl_bench.runs.model_files import save_model
from ldvrl_runtime.frames import FrameSpec

SPEC = FrameSpec(width=32, height=32, n_frames=2)
TOY = {"width": 32, "height": 32, "n_frames": 2, "max_steps": 12, "success_steps": 10}


def toy_teacher(folder: Path) -> Path:
    """Three seeded tiny DQNs of one toy setting, ensembled under the cautious rule with mirror twins."""
    srcs = []
    for k in range(3):
        torch.manual_seed(20 + k)
        agent = DQNAgent(DQNConfig(network=NetworkConfig(fc_dims=(8,))), SPEC)
        save_model(folder / f"s{k}.pt", agent, RunConfig(env="toy", env_kwargs=TOY, seed=20 + k), SPEC, episode=100)
        srcs.append(folder / f"s{k}.pt")
    ens = folder / "ens.pt"
    ensemble_models(srcs, ens, rule="cautious", mirror=True)
    return ens

"""THE model-file format: ``save_model`` / ``load_model``, and the one safe torch load.

A model file (``runs/NAME/model.pt``, ``weights/NAME.pt``) is a ``torch.save`` of plain data and
tensors only:

* ``algo`` ("dqn" / "ddpg"), ``episode`` (training episodes done);
* ``agent_config``, ``run_config``, ``frame_spec``, ``env_config``: the configs as JSON-able dicts
  (rebuilt with THE config rule, :func:`ldvrl_runtime.configs.config_from_dict`);
* ``policy``: the state dict of the network a deployed policy needs (DQN: the online Q-network).

Every torch file the project reads (model files and checkpoints) goes through :func:`load_torch_file`,
which uses ``torch.load(weights_only=True)``: tensors, dicts, lists and primitives only, so a crafted
file cannot run code when it is loaded (a pickle with a ``__reduce__`` payload is refused).
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

from ldvrl_bench.agents.protocol import Agent
from ldvrl_bench.agents.registry import agent_config_from_dict, make_agent
from ldvrl_runtime.configs import config_from_dict
from ldvrl_runtime.fileio import atomic_open
from ldvrl_runtime.frames import FrameSpec

if TYPE_CHECKING:  # training imports this module
    from ldvrl_bench.runs.config import RunConfig


def save_torch_file(obj: Any, path: Path) -> None:
    """``torch.save`` through THE atomic write."""
    with atomic_open(path, "wb") as fh:
        torch.save(obj, fh)


def load_torch_file(path: Path, what: str = "model file") -> Any:
    """``torch.load(path, weights_only=True)``; ValueError naming the file when missing, damaged or unsafe.

    ``weights_only=True`` rebuilds tensors and plain containers only: a file holding any other object
    (a pickled class, a ``__reduce__`` payload) is refused before anything in it runs.
    """
    if not path.is_file():
        raise ValueError(f"{what} missing: {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises UnpicklingError (unsafe), RuntimeError / EOFError (damage)
        # torch says "Weights only load failed" for damage too; a refused object is an unsupported GLOBAL
        if isinstance(e, pickle.UnpicklingError) and "GLOBAL" in str(e):
            raise ValueError(f"{what} {path} holds objects other than tensors and plain data: refused "
                             f"(loading it could run code)") from e
        if isinstance(e, pickle.UnpicklingError):
            raise ValueError(f"{what} is not a torch file, or is corrupt or truncated: {path}") from e
        raise ValueError(f"{what} is corrupt or truncated: {path} ({type(e).__name__}: {e})") from e


def save_model(path: Path, agent: Agent, run_config: RunConfig, spec: FrameSpec, episode: int,
               env_config: dict[str, Any] | None = None) -> None:
    """The deployable policy: weights + the configs needed to rebuild the network and its env (atomic)."""
    save_torch_file({"algo": agent.algo, "agent_config": agent.config.to_dict(),
                     "run_config": run_config.to_dict(), "frame_spec": spec.to_dict(),
                     "env_config": env_config, "episode": episode, "policy": agent.policy_state_dict()}, path)


def first_non_finite(state: Any, prefix: str = "") -> tuple[str, int, int] | None:
    """(name, NaN-or-inf count, size) of the first floating tensor of a (nested) state dict that is not all
    finite, in the dict's order; None when every one is."""
    if isinstance(state, torch.Tensor):
        if state.is_floating_point() or state.is_complex():
            n = int((~torch.isfinite(state)).sum())
            if n:
                return prefix or "tensor", n, state.numel()
        return None
    if isinstance(state, dict):
        items: Any = state.items()
    elif isinstance(state, (list, tuple)):
        items = enumerate(state)
    else:
        return None
    for key, value in items:
        found = first_non_finite(value, f"{prefix}.{key}" if prefix else str(key))
        if found is not None:
            return found
    return None


def load_model(path: str | os.PathLike[str]) -> tuple[Agent, dict[str, Any]]:
    """Rebuild the agent saved by :func:`save_model`; returns (agent, the saved record).

    Raises:
        ValueError: naming the file if it is missing, damaged, unsafe or not an ldvrl-bench model, or if a
            weight of its policy is NaN or inf (naming the first such tensor): such a model acts on garbage.
    """
    rec = load_torch_file(Path(path))
    try:
        bad = first_non_finite(rec["policy"])
        if bad is not None:
            name, n, total = bad
            raise ValueError(f"model file {path} holds non-finite weights: {name} has {n} NaN or inf of {total} "
                             f"values (a diverged run?); it is not used")
        algo = rec["algo"]
        cfg = agent_config_from_dict(algo, rec["agent_config"])
        spec = config_from_dict(FrameSpec, rec["frame_spec"])
        agent = make_agent(algo, cfg, spec)
        agent.load_policy_state_dict(rec["policy"])
    except (KeyError, TypeError, RuntimeError) as e:
        raise ValueError(f"model file {path} is not an ldvrl-bench model ({type(e).__name__}: {e})") from e
    return agent, rec

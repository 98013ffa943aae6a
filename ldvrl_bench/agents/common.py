"""Pieces shared by the DQN and DDPG agents: torch set-up, batch conversion, seeding, config checks."""

from __future__ import annotations

import math
import random
from dataclasses import asdict, fields
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from ldvrl_bench.agents.replay import Batch

PRECISIONS = ("fp32", "bf16")


def seed_everything(seed: int) -> None:
    """Seed python's, numpy's global and torch's RNGs (the loop's own numpy Generator is separate)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 - the legacy global RNG, for third-party code
    torch.manual_seed(seed)


def set_torch_threads(n: int) -> None:
    """Set torch's intra-op threads (``n`` >= 1); inter-op is kept at 1 (no parallel graph branches)."""
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"torch_threads must be an integer >= 1, got {n!r}")
    torch.set_num_threads(n)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:  # can only be set once per process, before any parallel work
        pass


def rng_state() -> dict[str, Any]:
    """Python, numpy-global and torch RNG states (for checkpoints)."""
    return {"python": random.getstate(), "numpy": np.random.get_state(),  # noqa: NPY002
            "torch": torch.get_rng_state()}


def set_rng_state(state: dict[str, Any]) -> None:
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])  # noqa: NPY002
    torch.set_rng_state(state["torch"])


def to_tensor_frames(x: np.ndarray, channels_last: bool) -> torch.Tensor:
    """Normalised float32 frames (B, C, H, W) -> torch tensor (channels_last memory format if asked)."""
    t = torch.from_numpy(np.ascontiguousarray(x))
    return t.contiguous(memory_format=torch.channels_last) if channels_last else t


def batch_to_tensors(batch: Batch, channels_last: bool) -> dict[str, torch.Tensor]:
    """A replay Batch -> torch tensors (no copies of the frames beyond the memory-format change)."""
    return {
        "frames": to_tensor_frames(batch.frames, channels_last),
        "bbox": torch.from_numpy(batch.bbox),
        "actions": torch.from_numpy(batch.actions),
        "rewards": torch.from_numpy(batch.rewards),
        "terminated": torch.from_numpy(batch.terminated),
        "next_frames": to_tensor_frames(batch.next_frames, channels_last),
        "next_bbox": torch.from_numpy(batch.next_bbox),
    }


def prepare_module(module: nn.Module, channels_last: bool) -> nn.Module:
    """Put a network in channels_last memory format when asked (a no-op for the math)."""
    return module.to(memory_format=torch.channels_last) if channels_last else module  # type: ignore[call-overload]


def autocast(precision: str) -> torch.autocast:
    """The forward-pass autocast context of ``precision`` ("bf16" = CPU bfloat16 autocast)."""
    return torch.autocast("cpu", dtype=torch.bfloat16, enabled=(precision == "bf16"))


def make_adam(params: Any, lr: float, eps: float, fused: bool = True) -> torch.optim.Adam:
    """Adam; ``fused`` uses the fused CPU kernel (same update rule, ~10 ms less per update here)."""
    return torch.optim.Adam(params, lr=lr, eps=eps, fused=fused)


def soft_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """theta' <- tau * theta + (1 - tau) * theta' (paper Eq. 7), in place."""
    with torch.no_grad():
        for tp, p in zip(target.parameters(), online.parameters(), strict=True):
            tp.lerp_(p, tau)


def hard_update(target: nn.Module, online: nn.Module) -> None:
    """theta' <- theta."""
    target.load_state_dict(online.state_dict())


def validate_config(cfg: Any, name: str) -> None:
    """Checks shared by the agent configs; raises ValueError naming the field."""

    def bad(field_name: str, why: str) -> ValueError:
        return ValueError(f"{name}.{field_name} {why}, got {getattr(cfg, field_name)!r}")

    for f in fields(cfg):
        v = getattr(cfg, f.name)
        if isinstance(v, float) and not math.isfinite(v):
            raise bad(f.name, "must be finite")
    for f_name in ("buffer_size", "batch_size", "train_frequency", "gradient_steps"):
        v = getattr(cfg, f_name)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise bad(f_name, "must be an integer >= 1")
    if not isinstance(cfg.learning_starts, int) or cfg.learning_starts < 0:
        raise bad("learning_starts", "must be an integer >= 0")
    if not 0.0 <= cfg.gamma <= 1.0:
        raise bad("gamma", "must be in [0, 1]")
    if cfg.precision not in PRECISIONS:
        raise bad("precision", f"must be one of {PRECISIONS}")
    if cfg.max_grad_norm is not None and not cfg.max_grad_norm > 0:
        raise bad("max_grad_norm", "must be > 0 or None")


class PresetConfig:
    """What the algorithms' config dataclasses share: presets by name and a dict round trip.

    Subclasses are frozen dataclasses with a ``network`` field and ``paper`` / ``tuned`` classmethods,
    and set ``ALGO`` (for messages) and ``PRESETS``.
    """

    ALGO: ClassVar[str] = "agent"
    PRESETS: ClassVar[tuple[str, ...]] = ("paper", "tuned")

    @classmethod
    def preset_named(cls, name: str, **overrides: Any) -> Any:
        """The ``paper`` or ``tuned`` preset with ``overrides`` applied."""
        if name not in cls.PRESETS:
            raise ValueError(f"{cls.ALGO} preset must be one of {cls.PRESETS}, got {name!r}")
        return getattr(cls, name)(**overrides)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Any:
        from ldvrl_bench.agents.networks import NetworkConfig

        d = dict(d)
        d["network"] = NetworkConfig.from_dict(d["network"])
        return cls(**d)


"""Pieces shared by the DQN and DDPG agents: the off-policy config base, torch set-up, batch conversion, seeding."""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch
from torch import nn

from ldvrl_bench.agents.networks import NetworkConfig
from ldvrl_bench.agents.replay import Batch
from ldvrl_runtime.configs import config_from_dict, config_to_dict
from ldvrl_runtime.provenance import native_bf16

PRECISIONS = ("fp32", "bf16")
ConfigT = TypeVar("ConfigT", bound="OffPolicyConfig")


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
    """Python, numpy-global and torch RNG states as plain data and tensors (checkpoints load them with
    ``torch.load(weights_only=True)``: no numpy arrays, no arbitrary objects)."""
    version, internal, gauss = random.getstate()
    np_state = np.random.get_state(legacy=False)  # noqa: NPY002
    if not isinstance(np_state, dict):  # pragma: no cover - numpy always gives a dict with legacy=False
        raise TypeError("numpy RNG state is not a dict")
    return {"python": {"version": version, "internal": list(internal), "gauss_next": gauss},
            "numpy": {**np_state, "state": {"key": torch.from_numpy(np_state["state"]["key"].astype(np.int64)),
                                            "pos": int(np_state["state"]["pos"])}},
            "torch": torch.get_rng_state()}


def set_rng_state(state: dict[str, Any]) -> None:
    py = state["python"]
    random.setstate((py["version"], tuple(py["internal"]), py["gauss_next"]))
    np_state = dict(state["numpy"])
    np_state["state"] = {"key": np.asarray(state["numpy"]["state"]["key"], dtype=np.uint32),
                         "pos": int(state["numpy"]["state"]["pos"])}
    np.random.set_state(np_state)  # noqa: NPY002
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


def slow_precision_warning(precision: str, flags: frozenset[str] | None = None) -> str | None:
    """A one-line warning when ``precision`` will be slow on this CPU (bf16 without hardware bf16), else None.

    The tuned presets use bf16 for speed on CPUs that have it (-27% per update on an AVX512-BF16 Xeon); on
    others the same setting is ~8x slower than fp32 (7.7x on an AVX2 AMD EPYC), and a user would only see it
    in the progress bar's ETA.
    """
    if precision != "bf16" or native_bf16(flags):
        return None
    return ("warning: precision bf16 on a CPU without hardware bfloat16 (no AVX512-BF16 or AMX flag): each "
            "update runs ~8x slower than fp32 here (docs/agents.md, speed); pass --precision fp32")


def choose_precision(preset: str, given: str | None = None, flags: frozenset[str] | None = None,
                     what: str = "the preset") -> tuple[str, str | None]:
    """The update precision for this CPU, and the line that says so when it is not ``preset``'s.

    An explicit ``given`` (``--precision``) wins. Otherwise bf16 is kept only where the CPU does bfloat16 in
    hardware (AVX512-BF16 or AMX: -27% per update); elsewhere it runs ~8x slower than fp32 (1.5 s vs 0.19 s
    per update on an AVX2 EPYC), so fp32 is chosen and a line says why. The choice lands in the run's config.
    """
    if given is not None:
        return given, None
    if preset == "bf16" and not native_bf16(flags):
        return "fp32", (f"precision: fp32 ({what}'s bf16 needs hardware bfloat16 (AVX512-BF16 or AMX), which "
                        f"this CPU lacks: ~8x slower per update here; --precision bf16 forces it)")
    return preset, None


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


#: The largest replay buffer a config may ask for: 100x the paper's 10,000 (and about 50 GB of frames when full).
MAX_BUFFER_SIZE = 1_000_000


@dataclass(frozen=True)
class OffPolicyConfig:
    """What the DQN and DDPG configs share: the replay, the update schedule, terminal handling, the networks
    and the update's numerics, with one validation (CleanRL style: each field documented under it).

    Subclasses are frozen dataclasses that add their algorithm's fields, set ``ALGO`` (for messages) and
    ``PRESETS``, define ``paper`` / ``tuned`` classmethods and extend ``__post_init__`` (calling this one).
    """

    ALGO: ClassVar[str] = "agent"
    PRESETS: ClassVar[tuple[str, ...]] = ("paper", "tuned")

    preset: str = "paper"
    """name of the preset these values started from ("paper" or "tuned"; informational)"""
    buffer_size: int = 10_000
    """replay capacity in transitions (paper 4.8: 10,000)"""
    learning_starts: int = 1_000
    """random-action warm-up steps before training starts (paper 4.8: 1,000; not counted as episodes)"""
    batch_size: int = 64
    """transitions per update (paper 4.8: 64)"""
    adam_eps: float = 1e-8
    """Adam epsilon (not in the paper; torch default)"""
    gamma: float = 0.99
    """discount factor (not in the paper; 0.99)"""
    train_frequency: int = 1
    """env steps between update rounds (1 = one round per step, Algorithms 1 and 2)"""
    gradient_steps: int = 1
    """updates per round (Algorithm 2's num_updates)"""
    max_grad_norm: float | None = None
    """clip the gradient's global norm (of each network) to this; None = no clipping (paper)"""
    timeout_is_terminal: bool = False
    """treat a time-limit truncation as terminal (False: bootstrap through it)"""
    success_is_terminal: bool = True
    """stop bootstrapping at a success (the env's 50-step cut-off); False treats it like a time limit
    (the tracking task itself goes on; the streak count is not observed)"""
    network: NetworkConfig = field(default_factory=NetworkConfig)
    """encoder and head sizes (DDPG: actor and critic use the same architecture)"""
    precision: str = "fp32"
    """update precision, "fp32" or "bf16" (bf16 autocast of the encoders in the update; heads, weights, Adam fp32)"""
    channels_last: bool = True
    """channels_last memory format for conv layers (same math, faster on CPU)"""

    def __post_init__(self) -> None:
        """Checks shared by the agent configs; raises ValueError naming the field."""
        name = type(self).__name__

        def bad(field_name: str, why: str) -> ValueError:
            return ValueError(f"{name}.{field_name} {why}, got {getattr(self, field_name)!r}")

        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise bad(f.name, "must be finite")
        if self.preset not in self.PRESETS:
            raise bad("preset", f"must be one of {self.PRESETS}")
        for f_name in ("buffer_size", "batch_size", "train_frequency", "gradient_steps"):
            v = getattr(self, f_name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise bad(f_name, "must be an integer >= 1")
        if self.buffer_size > MAX_BUFFER_SIZE:
            raise bad("buffer_size", f"must be at most {MAX_BUFFER_SIZE:,} transitions (the replay arrays' index "
                                     f"tables alone would take {self.buffer_size * 8 / 2**30:,.0f} GiB)")
        if not isinstance(self.learning_starts, int) or self.learning_starts < 0:
            raise bad("learning_starts", "must be an integer >= 0")
        if not 0.0 <= self.gamma <= 1.0:
            raise bad("gamma", "must be in [0, 1]")
        if self.precision not in PRECISIONS:
            raise bad("precision", f"must be one of {PRECISIONS}")
        if self.max_grad_norm is not None and not self.max_grad_norm > 0:
            raise bad("max_grad_norm", "must be > 0 or None")
        if not isinstance(self.network, NetworkConfig):
            raise ValueError(f"{name}.network must be a NetworkConfig, got {type(self.network).__name__}")

    def check_positive(self, *names: str) -> None:
        """ValueError naming the first of ``names`` that is not > 0 (learning rates)."""
        for n in names:
            if not getattr(self, n) > 0:
                raise ValueError(f"{type(self).__name__}.{n} must be > 0, got {getattr(self, n)!r}")

    @classmethod
    def preset_named(cls: type[ConfigT], name: str, **overrides: Any) -> ConfigT:
        """The ``paper`` or ``tuned`` preset with ``overrides`` applied."""
        if name not in cls.PRESETS:
            raise ValueError(f"{cls.ALGO} preset must be one of {cls.PRESETS}, got {name!r}")
        made: ConfigT = getattr(cls, name)(**overrides)
        return made

    def to_dict(self) -> dict[str, Any]:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls: type[ConfigT], d: dict[str, Any]) -> ConfigT:
        """THE config rule (:func:`ldvrl_runtime.configs.config_from_dict`): unknown keys refused by name,
        missing ones get their defaults."""
        return config_from_dict(cls, d)

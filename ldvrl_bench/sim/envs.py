"""The environments training and evaluation run in, built through ``gymnasium.make`` by id.

``RunConfig.env`` names one: a registered id (``ldvrl/UAVTracking-v0``, ``ldvrl/ToyTracking-v0``) or
the short names ``uav`` / ``toy`` that run files written before the toy task was registered use.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from ldvrl_bench import ENV_ID, TOY_ENV_ID
from ldvrl_bench.sim.config import EnvConfig
from ldvrl_runtime.frames import OBS_FRAMES_KEY, FrameSpec

#: Short names accepted for the registered ids.
ENV_ALIASES = {"uav": ENV_ID, "toy": TOY_ENV_ID}
#: Every value ``RunConfig.env`` accepts.
ENVS = (*ENV_ALIASES, *ENV_ALIASES.values())


def env_id(env: str) -> str:
    """The Gymnasium id of ``env`` (a short name or an id); ValueError listing the valid ones."""
    if env in ENV_ALIASES:
        return ENV_ALIASES[env]
    if env in ENV_ALIASES.values():
        return env
    raise ValueError(f"env must be one of {ENVS}, got {env!r}")


def make_env(env: str, env_kwargs: dict[str, Any], input_kind: str) -> gym.Env[Any, Any]:
    """``gymnasium.make`` the env named by ``env`` with ``env_kwargs`` and the observation kind of ``input_kind``.

    For the tracking env ``env_kwargs`` are ``EnvConfig`` fields (checked by its rule: unknown keys
    named); for the toy task, its constructor arguments.
    """
    eid = env_id(env)
    obs_mode = "depth" if input_kind == "depth" else "rgb"
    if eid == ENV_ID:
        return gym.make(eid, config=EnvConfig.from_dict(dict(env_kwargs)), obs_mode=obs_mode)
    return gym.make(eid, obs_mode=obs_mode, **env_kwargs)


def env_config_dict(env: gym.Env[Any, Any]) -> dict[str, Any]:
    """The full configuration of an environment, for the run record (what ``make_env`` needs to rebuild it)."""
    cfg = getattr(env.unwrapped, "config", None)
    if cfg is None or not hasattr(cfg, "to_dict"):
        raise ValueError(f"{type(env.unwrapped).__name__} has no config with to_dict(): cannot record it")
    return dict(cfg.to_dict())


def frame_spec_for(env: gym.Env[Any, Any], input_kind: str) -> FrameSpec:
    """The FrameSpec of an env's observations (shape from its observation space)."""
    space = env.observation_space
    key = OBS_FRAMES_KEY.get(input_kind, input_kind)
    spaces = getattr(space, "spaces", {})
    if key not in spaces:
        raise ValueError(f"environment observations have no {key!r} (input_kind={input_kind!r})")
    n, h, w = spaces[key].shape[:3]
    base = env.unwrapped
    cfg = getattr(base, "config", None)
    max_depth = float(getattr(cfg, "max_depth_m", getattr(base, "max_depth_m", 20.0)))
    return FrameSpec(width=int(w), height=int(h), n_frames=int(n), max_depth_m=max_depth, input_kind=input_kind)

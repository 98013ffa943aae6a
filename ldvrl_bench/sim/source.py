"""The simulator as an ``ldvrl-run`` source: TrackingEnv flown closed-loop by the runtime's commands.

Registered in the entry-point group ``ldvrl_runtime.sources`` as ``sim`` (pyproject), so the runtime
finds it without importing the toolkit. Each env step becomes its ``n_frames`` camera frames (depth,
RGB and segmentation), the last one marked ``decide``; the tracker's command comes back through
:meth:`SimSource.actuate`, is mapped to the action it encodes, and steps the env. Episodes end as the
env ends them, with the env's outcome, so ``ldvrl-run`` counts successes exactly as ``ldvrl-bench
evaluate`` does on the same env seeds.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

from ldvrl_bench.sim.config import EnvConfig
from ldvrl_bench.sim.env import TrackingEnv
from ldvrl_runtime.actions import N_ACTIONS, Action, ActionSpeeds, VelocityCommand
from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.io.base import EpisodeEnd, EpisodeStart, Event, Frame
from ldvrl_runtime.seeds import eval_env_seeds


class SimSource:
    """TrackingEnv as a closed-loop source.

    Args:
        env_seeds: one episode per reset seed.
        spec: the policy's frame layout; the env's camera is set to it.
        speeds: the policy's action speeds; the env applies them.
        env_kwargs: other EnvConfig fields (defaults otherwise).

    Raises:
        ValueError: an RGB spec with a frame size the env cannot render, or a bad env field.
    """

    def __init__(self, env_seeds: Sequence[int], spec: FrameSpec, speeds: ActionSpeeds,
                 env_kwargs: dict[str, Any] | None = None) -> None:
        if not env_seeds:
            raise ValueError("the simulator source needs at least one env seed")
        cfg = EnvConfig.from_dict(dict(env_kwargs or {})).replace(
            frame_width=spec.width, frame_height=spec.height, n_frames=spec.n_frames, max_depth_m=spec.max_depth_m,
            speeds=speeds)
        self.config = cfg
        self.env_seeds = [int(s) for s in env_seeds]
        self.env = TrackingEnv(config=cfg, obs_mode="full")
        self._actions = {speeds.command(a): a for a in range(N_ACTIONS)}
        self._pending: VelocityCommand | None = None
        self.missing_commands = 0

    def describe(self) -> dict[str, Any]:
        return {"name": "sim", "env_seeds": self.env_seeds, "env_config": self.config.to_dict(),
                "missing_commands": self.missing_commands}

    def actuate(self, command: VelocityCommand) -> None:
        """The command for the frames just yielded (must be one of the action table's commands)."""
        if command not in self._actions:
            raise ValueError(f"the simulator flies the 8 actions of Table 1; {command} is none of them")
        self._pending = command

    def __iter__(self) -> Iterator[Event]:
        cfg, env = self.config, self.env
        n, dt, period = cfg.n_frames, cfg.action_duration_s, cfg.frame_interval_s
        try:
            for e, seed in enumerate(self.env_seeds):
                obs, info = env.reset(seed=seed)
                yield EpisodeStart(e, env_seed=seed, target_id=env.target_id, frame_period_s=period,
                                   info={"world_seed": cfg.world_seed})
                step, ret = 0, 0.0
                while True:
                    for j in range(n):
                        yield Frame(timestamp_s=round((step + 1) * dt - (n - 1 - j) * period, 9),
                                    depth_m=obs["depth_frames"][j], rgb=obs["rgb_frames"][j],
                                    seg=obs["seg_frames"][j], decide=j == n - 1)
                    cmd, self._pending = self._pending, None
                    if cmd is None:  # nobody commanded: hold position, like a failsafe sink
                        self.missing_commands += 1
                        action = int(Action.HOVER)
                    else:
                        action = self._actions[cmd]
                    obs, r, term, trunc, info = env.step(action)
                    step += 1
                    ret += float(r)
                    if term or trunc:
                        break
                yield EpisodeEnd(e, outcome=str(info["outcome"]), success=bool(info["is_success"]), length=step,
                                 info={"return": ret, "env_seed": seed})
        finally:
            env.close()


def make_sim_source(*, spec: FrameSpec, speeds: ActionSpeeds, episodes: int = 20, seeds: Sequence[int] = (0,),
                    env_kwargs: dict[str, Any] | None = None, **_: Any) -> SimSource:
    """Entry point ``ldvrl_runtime.sources: sim``: evaluation episodes on ``evaluate``'s env seeds."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    return SimSource(eval_env_seeds(seeds, episodes), spec, speeds, env_kwargs)

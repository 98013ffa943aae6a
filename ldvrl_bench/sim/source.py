"""The simulator as an ``ldvrl-run`` source: TrackingEnv flown closed-loop by the runtime's commands.

Registered in the entry-point group ``ldvrl_runtime.sources`` as ``sim`` (pyproject), so the runtime
finds it without importing the toolkit. Each env step becomes its ``n_frames`` camera frames (depth,
RGB and segmentation), the last one marked ``decide``; the tracker's command comes back through
:meth:`SimSource.actuate`, is mapped to the action it encodes, and steps the env. Episodes end as the
env ends them, with the env's outcome, so ``ldvrl-run`` counts successes exactly as ``ldvrl-bench
evaluate`` does on the same env seeds.

The event generation lives once, in :class:`SimEpisodes`; a subclass says only how the next action is
obtained (:meth:`SimEpisodes._next_action`): :class:`SimSource` takes it from ``actuate`` in-process,
``sim/mavlink_source.py`` from set-points that arrived over MAVLink (the gym-pybullet-drones split of
one simulation and several ways of commanding it).
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from typing import Any

from ldvrl_bench.sim.config import EnvConfig
from ldvrl_bench.sim.env import TrackingEnv
from ldvrl_runtime.actions import N_ACTIONS, Action, ActionSpeeds, VelocityCommand
from ldvrl_runtime.frames import FrameSpec
from ldvrl_runtime.io.base import EpisodeEnd, EpisodeStart, Event, Frame
from ldvrl_runtime.seeds import eval_env_seeds


class SimEpisodes:
    """TrackingEnv episodes as source events; subclasses supply the action of each step.

    Args:
        env_seeds: one episode per reset seed.
        spec: the policy's frame layout; the env's camera is set to it.
        speeds: the policy's action speeds; the env applies them.
        env_kwargs: other EnvConfig fields (defaults otherwise).

    Attributes:
        command_latency_ms: per decision, the wall time from handing the ``decide`` frame to the consumer
            to the command reaching the world (in-process: ``actuate``; MAVLink: the vehicle receiving it).

    Raises:
        ValueError: an RGB spec with a frame size the env cannot render, or a bad env field.
    """

    name = "sim"
    #: Frame timestamps run on over episodes (a vehicle's time since boot) instead of restarting at each.
    continuous_clock = False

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
        self.command_latency_ms: list[float] = []
        #: The source-clock time of the env's current state (= the newest frame's timestamp).
        self.now_s = 0.0
        self._handed_s: float | None = None  # perf_counter when the newest decide frame was handed over
        self._state: dict[str, Any] | None = None  # the env's info of its current state (reset / last step)

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "env_seeds": self.env_seeds, "env_config": self.config.to_dict()}

    def poses(self) -> dict[str, Any] | None:
        """The vehicle's and the target's pose in the world frame (x, y horizontal, z up; yaw counter-clockwise
        from +x) at the env's current state, which is the newest frame's time: ``{"vehicle": (xyz, yaw_rad),
        "target": (xyz, None)}`` (the env reports no target heading). What a flight recorder draws in 3D."""
        info = self._state
        if info is None:
            return None
        return {"vehicle": (tuple(float(v) for v in info["uav_position"]), float(info["uav_yaw"])),
                "target": (tuple(float(v) for v in info["target_position"]), None)}

    # -- hooks ----------------------------------------------------------------------------------------
    def _next_action(self, step: int, decide_time_s: float) -> int | str | VelocityCommand:
        """The action id of this step (called after the step's frames were consumed), a free velocity
        command (a vehicle following any set-point), or a string: the episode ends here with that outcome
        (a vehicle told to land)."""
        raise NotImplementedError

    def _before_frame(self, step: int, index: int) -> None:
        """Called before frame ``index`` (0 .. n_frames - 1) of ``step`` is handed over (pacing)."""

    def _before_decide(self) -> None:
        """Called just before a ``decide`` frame is handed to the consumer."""

    def _episode_started(self, episode: int, seed: int, info: dict[str, Any]) -> None:
        """Called after each reset, before its EpisodeStart is yielded."""

    def _stepped(self, info: dict[str, Any]) -> None:
        """Called after each env step with the step's info (``now_s`` is already the new state's time)."""

    # -- the events -----------------------------------------------------------------------------------
    def __iter__(self) -> Iterator[Event]:
        cfg, env = self.config, self.env
        n, dt, period = cfg.n_frames, cfg.action_duration_s, cfg.frame_interval_s
        origin = 0.0
        try:
            for e, seed in enumerate(self.env_seeds):
                obs, info = env.reset(seed=seed)
                self._state = info
                self.now_s = round(origin + dt, 9)
                self._episode_started(e, seed, info)
                yield EpisodeStart(e, env_seed=seed, target_id=env.target_id, frame_period_s=period,
                                   info={"world_seed": cfg.world_seed})
                step, ret, ended_by = 0, 0.0, None
                while True:
                    newest = round(origin + (step + 1) * dt, 9)
                    for j in range(n):
                        frame = Frame(timestamp_s=round(origin + (step + 1) * dt - (n - 1 - j) * period, 9),
                                      depth_m=obs["depth_frames"][j], rgb=obs["rgb_frames"][j],
                                      seg=obs["seg_frames"][j], decide=j == n - 1)
                        self._before_frame(step, j)
                        if frame.decide:
                            self._before_decide()
                            self._handed_s = time.perf_counter()
                        yield frame
                    action = self._next_action(step, newest)
                    if isinstance(action, str):
                        ended_by = action
                        break
                    obs, r, term, trunc, info = env.step_command(action) \
                        if isinstance(action, VelocityCommand) else env.step(action)
                    step += 1
                    self._state = info
                    self.now_s = round(origin + (step + 1) * dt, 9)
                    self._stepped(info)
                    ret += float(r)
                    if term or trunc:
                        break
                if ended_by is not None:
                    yield EpisodeEnd(e, outcome=ended_by, success=False, length=step,
                                     info={"return": ret, "env_seed": seed})
                else:
                    yield EpisodeEnd(e, outcome=str(info["outcome"]), success=bool(info["is_success"]),
                                     length=step, info={"return": ret, "env_seed": seed})
                if self.continuous_clock:  # the next episode starts after this one's last step
                    origin = round(origin + (step + 2) * dt, 9)
        finally:
            env.close()

    def _latency_since_handoff(self, now_s: float) -> None:
        if self._handed_s is not None:
            self.command_latency_ms.append((now_s - self._handed_s) * 1e3)
            self._handed_s = None


class SimSource(SimEpisodes):
    """TrackingEnv as a closed-loop source: the tracker's command comes back in-process (``actuate``).

    Args: as :class:`SimEpisodes`.
    """

    def __init__(self, env_seeds: Sequence[int], spec: FrameSpec, speeds: ActionSpeeds,
                 env_kwargs: dict[str, Any] | None = None) -> None:
        super().__init__(env_seeds, spec, speeds, env_kwargs)
        self._actions = {speeds.command(a): a for a in range(N_ACTIONS)}
        self._pending: VelocityCommand | None = None
        self.missing_commands = 0

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "missing_commands": self.missing_commands}

    def actuate(self, command: VelocityCommand) -> None:
        """The command for the frames just yielded (must be one of the action table's commands)."""
        if command not in self._actions:
            raise ValueError(f"the simulator flies the 8 actions of Table 1; {command} is none of them")
        self._latency_since_handoff(time.perf_counter())
        self._pending = command

    def _next_action(self, step: int, decide_time_s: float) -> int | str:
        cmd, self._pending = self._pending, None
        if cmd is None:  # nobody commanded: hold position, like a failsafe sink
            self.missing_commands += 1
            return int(Action.HOVER)
        return self._actions[cmd]


def make_sim_source(*, spec: FrameSpec, speeds: ActionSpeeds, episodes: int = 20, seeds: Sequence[int] = (0,),
                    env_kwargs: dict[str, Any] | None = None, **_: Any) -> SimSource:
    """Entry point ``ldvrl_runtime.sources: sim``: evaluation episodes on ``evaluate``'s env seeds."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    return SimSource(eval_env_seeds(seeds, episodes), spec, speeds, env_kwargs)

"""A tiny tracking task with the TrackingEnv's observation/action contract, for fast learning tests.

A target drifts left and right in front of a camera; turning left/right (or moving sideways) shifts it
in the image. The observation has the same keys, dtypes and layout as :class:`ldvrl_bench.sim.TrackingEnv`
(``depth_frames`` float32 (n, H, W) metres oldest first, optional ``rgb_frames`` uint8 (n, H, W, 3),
``bounding_box`` float32 (4,) pixels, all -1 when not visible), only smaller, and the same 8 actions.

Rules: reward 1 - 2|cx - 0.5| while the box is inside the central half of the frame, else
-2|cx - 0.5| (bounded in [-1, 1]); the episode terminates with outcome "lost" (reward -1) when the
target leaves the frame, with "success" after ``success_steps`` consecutive steps in view, and is
truncated at ``max_steps``. A servo that turns towards the box succeeds almost always; random actions
lose the target within ~10-20 steps. The optimal action depends on the box alone, so a DQN that learns
anything reaches a high return quickly: a broken update does not. With ``reward_delay=1`` and
``lost_reward=0`` (the learning test's setting) no reward depends on the current action, so only a
learner whose bootstrapping works can tell actions apart.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ldvrl_runtime.actions import N_ACTIONS, Action

#: Horizontal image shift (fraction of the width) of each action; positive moves the target right.
_SHIFT = {Action.TURN_LEFT: 0.12, Action.TURN_RIGHT: -0.12, Action.MOVE_LEFT: 0.06, Action.MOVE_RIGHT: -0.06}


@dataclass(frozen=True)
class ToyConfig:
    """The toy task's constructor arguments (``ToyTrackingEnv.config``; the run record stores them)."""

    width: int
    height: int
    n_frames: int
    max_depth_m: float
    max_steps: int
    success_steps: int
    drift: float
    reward_delay: int
    lost_reward: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class ToyTrackingEnv(gym.Env[dict[str, np.ndarray], int]):
    """See module doc.

    Args:
        width: frame width in pixels (>= 8).
        height: frame height in pixels (>= 8).
        n_frames: frames per observation.
        max_depth_m: depth clip range (background depth).
        obs_mode: "depth", "rgb" or "depth+rgb".
        max_steps: truncation limit.
        success_steps: consecutive in-view steps that end the episode as a success.
        drift: maximum target drift per step (fraction of the width).
        reward_delay: the centring reward of step t scores the target's position ``reward_delay`` steps
            earlier; with 1 (and ``lost_reward=0``) no reward depends on the current action, so only a
            learner that bootstraps (gamma > 0) can tell actions apart: a credit-assignment test.
        lost_reward: reward of the step that loses the target.
    """

    metadata = {"render_modes": []}

    def __init__(self, width: int = 64, height: int = 36, n_frames: int = 5, max_depth_m: float = 20.0,
                 obs_mode: str = "depth", max_steps: int = 40, success_steps: int = 30,
                 drift: float = 0.08, reward_delay: int = 0, lost_reward: float = -1.0) -> None:
        if obs_mode not in ("depth", "rgb", "depth+rgb"):
            raise ValueError(f"ToyTrackingEnv obs_mode must be depth, rgb or depth+rgb, got {obs_mode!r}")
        if width < 8 or height < 8 or n_frames < 1:
            raise ValueError(f"ToyTrackingEnv needs width, height >= 8 and n_frames >= 1, got "
                             f"{width}x{height}x{n_frames}")
        self.width, self.height, self.n_frames = int(width), int(height), int(n_frames)
        self.max_depth_m = float(max_depth_m)
        self.obs_mode = obs_mode
        self.max_steps, self.success_steps, self.drift = int(max_steps), int(success_steps), float(drift)
        if reward_delay < 0 or not -1.0 <= lost_reward <= 1.0:
            raise ValueError(f"ToyTrackingEnv needs reward_delay >= 0 and lost_reward in [-1, 1], got "
                             f"{reward_delay}, {lost_reward}")
        self.reward_delay, self.lost_reward = int(reward_delay), float(lost_reward)
        self.config = ToyConfig(self.width, self.height, self.n_frames, self.max_depth_m, self.max_steps,
                                self.success_steps, self.drift, self.reward_delay, self.lost_reward)
        obs_spaces: dict[str, spaces.Space] = {
            "bounding_box": spaces.Box(-1.0, float(max(width, height)), shape=(4,), dtype=np.float32)}
        if obs_mode in ("depth", "depth+rgb"):
            obs_spaces["depth_frames"] = spaces.Box(0.0, self.max_depth_m, shape=(n_frames, height, width),
                                                    dtype=np.float32)
        if obs_mode in ("rgb", "depth+rgb"):
            obs_spaces["rgb_frames"] = spaces.Box(0, 255, shape=(n_frames, height, width, 3), dtype=np.uint8)
        self._keys = set(obs_spaces)
        self.observation_space = spaces.Dict(obs_spaces)  # type: ignore[assignment]
        self.action_space = spaces.Discrete(N_ACTIONS)  # type: ignore[assignment]
        self._history: list[tuple[float, bool]] = []

    # ---------------------------------------------------------------------------------- rendering

    def _box(self, cx: float) -> np.ndarray:
        half_w = 0.08
        x1, x2 = (cx - half_w) * self.width, (cx + half_w) * self.width
        y1, y2 = 0.35 * self.height, 0.75 * self.height
        return np.array([x1, y1, x2, y2], dtype=np.float32)

    def _frame(self, cx: float, visible: bool) -> tuple[np.ndarray, np.ndarray]:
        depth = np.full((self.height, self.width), self.max_depth_m, dtype=np.float32)
        depth[int(0.8 * self.height):, :] = 0.5 * self.max_depth_m  # a floor
        rgb = np.full((self.height, self.width, 3), 90, dtype=np.uint8)
        if visible:
            x1, y1, x2, y2 = self._box(cx)
            c1, c2 = max(int(round(x1)), 0), min(int(round(x2)), self.width)
            r1, r2 = int(round(y1)), int(round(y2))
            depth[r1:r2, c1:c2] = 5.0
            rgb[r1:r2, c1:c2] = (200, 40, 40)
        return depth, rgb

    def _obs(self) -> dict[str, np.ndarray]:
        hist = self._history[-self.n_frames:]
        hist = [hist[0]] * (self.n_frames - len(hist)) + hist
        frames = [self._frame(cx, vis) for cx, vis in hist]
        cx, vis = self._history[-1]
        obs: dict[str, np.ndarray] = {
            "bounding_box": self._box(cx) if vis else np.full(4, -1.0, dtype=np.float32)}
        if "depth_frames" in self._keys:
            obs["depth_frames"] = np.stack([d for d, _ in frames])
        if "rgb_frames" in self._keys:
            obs["rgb_frames"] = np.stack([c for _, c in frames])
        return obs

    # ----------------------------------------------------------------------------------- dynamics

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        self._cx = float(self.np_random.uniform(0.35, 0.65))
        self._v = float(self.np_random.uniform(-self.drift, self.drift))
        self._t = 0
        self._in_view = 0
        self._history = [(self._cx, True)]
        return self._obs(), {"is_success": False, "outcome": "running"}

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(int(action)) or isinstance(action, bool):
            raise ValueError(f"action must be an integer in [0, {N_ACTIONS - 1}], got {action!r}")
        a = Action(int(action))
        if self.np_random.random() < 0.1:
            self._v = float(self.np_random.uniform(-self.drift, self.drift))
        self._cx += self._v + _SHIFT.get(a, 0.0)
        self._t += 1
        visible = 0.0 < self._cx < 1.0
        self._history.append((self._cx, visible))
        outcome = "running"
        terminated = False
        if not visible:
            reward, terminated, outcome = self.lost_reward, True, "lost"
        else:
            scored = self._history[max(0, len(self._history) - 1 - self.reward_delay)][0]
            err = abs(scored - 0.5)
            reward = (1.0 - 2.0 * err) if err < 0.25 else -2.0 * err
            self._in_view += 1
            if self._in_view >= self.success_steps:
                terminated, outcome = True, "success"
        truncated = not terminated and self._t >= self.max_steps
        if truncated:
            outcome = "truncated"
        info = {"is_success": outcome == "success", "outcome": outcome}
        return self._obs(), float(np.clip(reward, -1.0, 1.0)), terminated, truncated, info

"""Reference policies every learned policy is judged against: random, and a visual-servo controller."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ldvrl_runtime.actions import N_ACTIONS, Action
from ldvrl_runtime.frames import FRAME_HEIGHT, FRAME_WIDTH

#: The baselines :func:`make_policy` builds.
BASELINES = ("random", "servo")

__all__ = ["BASELINES", "RandomPolicy", "ServoGains", "ServoPolicy", "make_policy", "obstacle_ahead"]


class RandomPolicy:
    """Uniformly random actions from a seeded generator.

    Args:
        seed: seed of the action stream.
        n_actions: size of the discrete action space.
    """

    name = "random"

    def __init__(self, seed: int | None = 0, n_actions: int = N_ACTIONS) -> None:
        self._seed = seed
        self.n_actions = n_actions
        self._rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        """Restart the action stream (from ``seed`` when given)."""
        self._rng = np.random.default_rng(self._seed if seed is None else seed)

    def __call__(self, obs: dict[str, np.ndarray]) -> int:
        return int(self._rng.integers(self.n_actions))


@dataclass
class ServoGains:
    """Thresholds of the visual-servo controller, in pixels of a 128x72 frame unless stated.

    Attributes:
        center_tolerance_px: turn when the box centre is further than this from the frame centre.
        close_in_height_px: fly forward while the box is shorter than this.
        hold_height_px: never fly forward once the box is this tall (hold instead).
        low_box_px: descend when the box centre is this far below the frame centre (and high above).
        obstacle_depth_m: climb when anything but the target is nearer than this in the central window
            (a pixel reading 0 m, or not finite, is no reading and is never an obstacle: see
            :meth:`ServoPolicy._obstacle_ahead`).
        min_altitude_m: never descend below this altitude estimate (cannot be seen: kept via counting).
    """

    center_tolerance_px: float = 10.0
    close_in_height_px: float = 13.0
    hold_height_px: float = 24.0
    low_box_px: float = 22.0
    obstacle_depth_m: float = 2.5


class ServoPolicy:
    """A hand-written visual-servo controller working only from the observation.

    Rules, first match wins: climb if something other than the target is close ahead (depth; a 0 m
    pixel is a stereo camera's "no disparity" hole, not an obstacle);
    when the target is not visible, turn toward the side where it was last seen; turn toward the box
    centre when it is off-centre; descend when the box sits far below the centre; fly forward while the
    box is small; otherwise hold (hover).

    Args:
        gains: thresholds; defaults to ``ServoGains()``.
        width: frame width in pixels.
        height: frame height in pixels.
    """

    name = "servo"

    def __init__(self, gains: ServoGains | None = None, width: int = FRAME_WIDTH,
                 height: int = FRAME_HEIGHT) -> None:
        self.gains = gains or ServoGains()
        self.width = width
        self.height = height
        self._last_side = 0.0

    def reset(self, seed: int | None = None) -> None:
        self._last_side = 0.0

    def __call__(self, obs: dict[str, Any]) -> int:
        g = self.gains
        box = np.asarray(obs["bounding_box"], dtype=np.float32)
        visible = bool(box[2] > box[0])
        depth = obs.get("depth_frames")
        if depth is not None and self._obstacle_ahead(np.asarray(depth)[-1], box if visible else None):
            return int(Action.MOVE_UP)
        if not visible:
            return int(Action.TURN_LEFT if self._last_side < 0 else Action.TURN_RIGHT)
        cx = (box[0] + box[2]) / 2.0 - self.width / 2.0
        cy = (box[1] + box[3]) / 2.0 - self.height / 2.0
        h = box[3] - box[1]
        self._last_side = float(cx)
        if abs(cx) > g.center_tolerance_px:
            return int(Action.TURN_RIGHT if cx > 0 else Action.TURN_LEFT)
        if cy > g.low_box_px and h < g.hold_height_px:
            return int(Action.MOVE_DOWN)
        if h < g.close_in_height_px:
            return int(Action.MOVE_FORWARD)
        return int(Action.HOVER)

    def _obstacle_ahead(self, depth: np.ndarray, box: np.ndarray | None) -> bool:
        return obstacle_ahead(depth, box, self.gains.obstacle_depth_m)


def obstacle_ahead(depth: np.ndarray, box: np.ndarray | None, threshold_m: float) -> bool:
    """THE servo's obstacle test: whether a valid depth reading other than the target's is nearer than
    ``threshold_m`` in the central window of one depth frame (H, W, metres).

    The window is the central half of the rows and third of the columns, less the target's ``box`` (pixel x1, y1,
    x2, y2; one pixel wider each side; None: no box). A pixel reading 0 m (or NaN / inf) is no reading: stereo
    depth cameras stream 0 for "no disparity" (ROS REP 118), as the suite's ``stereo-depth`` condition does, and
    any user of one masks it before thresholding. With perfect depth (the renderer's nearest reading is its near
    plane, above 0) this changes nothing.
    """
    h, w = depth.shape
    win = depth[h // 4: 3 * h // 4, w // 3: 2 * w // 3].copy()
    if box is not None:  # the target itself is not an obstacle to climb over
        y0 = h // 4
        x0 = w // 3
        x1, y1, x2, y2 = (int(v) for v in box)
        win[max(0, y1 - y0 - 1): max(0, y2 - y0 + 1), max(0, x1 - x0 - 1): max(0, x2 - x0 + 1)] = np.inf
    valid = np.isfinite(win) & (win > 0.0)
    return bool(np.any(win[valid] < threshold_m))


def make_policy(name: str, seed: int | None = 0, env: Any = None) -> RandomPolicy | ServoPolicy:
    """THE baseline factory: "random" or "servo" by name.

    Args:
        name: "random" or "servo".
        seed: the random policy's action-stream seed.
        env: the env it will fly (the servo reads the frame size from its observation space; default
            128x72). Both the tracking env and the toy task (same observation contract) work.
    """
    if name == "random":
        n = getattr(getattr(env, "action_space", None), "n", N_ACTIONS)
        return RandomPolicy(seed, n_actions=int(n))
    if name == "servo":
        if env is None:
            return ServoPolicy()
        spaces = env.observation_space.spaces
        key = "depth_frames" if "depth_frames" in spaces else "rgb_frames"
        _, h, w = spaces[key].shape[:3]
        return ServoPolicy(width=int(w), height=int(h))
    raise ValueError(f"unknown baseline policy {name!r}: choose one of {BASELINES}")

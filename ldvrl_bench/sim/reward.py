"""The reward: paper Eq. (8), read so that it can be used (see docs/paper-notes.md, "Reward").

As printed, Eq. (8)'s two x-cases cover every box, so the height cases never fire, and with distance in
pixels an off-centre step (-distance) costs 30-70 times a collision. Our reading ("ldvrl" variant):

===========  ==========================================  ==================================
case         condition (checked in this order)           reward
===========  ==========================================  ==================================
collision    the UAV touched anything / left the area    -1
lost         the target is lost (episode ends)           -1
not_visible  no box, not yet lost                        penalty_floor (-0.9)
too_close    box height > 0.5 H (36 px)                  max(floor, -h / H)       in (-0.5, -0.9]
too_far      box height < 0.1 H (7.2 px)                 max(floor, -0.5 * 0.1 H / h)  in (-0.5, -0.9]
centered     x1 > 32 and x2 < 96 (band of 50 % width)    1 / (1 + d / d0), d0 = 16 px  in (0.33, 1]
off_center   otherwise                                   max(floor, -d / W)        in [-0.9, 0)
===========  ==========================================  ==================================

``d`` is the Euclidean distance in pixels from the box centre to the frame centre. Every non-terminal
step lies in [-0.9, 1]; collision and loss (-1 by default; any value <= the floor) are the worst single
steps. The "paper" variant is Eq. (8) literally (first match in printed order, distances in pixels, 1/d
bounded at d >= 1 px).

The "paper-normalised" variant (the third reading) keeps our case order and the height cases, but
gives the centred and off-centre cases Eq. (8)'s own shapes on a normalised distance
``d_n = d / (half-diagonal of the frame)`` (in [0, 1]): centred ``min(1, f / d_n)`` (1/d, scaled so it
reaches 1 at ``d_n = f = normalised_distance_floor``, 0.05 = 3.7 px), off-centre ``max(floor, -d_n)``
(-d). Every non-terminal step again lies in [-0.9, 1]. How each reading learns: docs/paper-notes.md.
"""

from __future__ import annotations

import math

import numpy as np

from ldvrl_bench.sim.config import RewardConfig

REWARD_CASES = ("collision", "lost", "not_visible", "too_close", "too_far", "centered", "off_center")


def center_band(width: int, fraction: float) -> tuple[float, float]:
    """(lo, hi) pixel columns of the central band: a box is centred when x1 > lo and x2 < hi."""
    return width * (1.0 - fraction) / 2.0, width * (1.0 + fraction) / 2.0


def compute_reward(bbox: np.ndarray | None, *, collided: bool, lost: bool, width: int, height: int,
                   cfg: RewardConfig) -> tuple[float, str]:
    """Reward of one step and the name of the case that produced it.

    Args:
        bbox: (x1, y1, x2, y2) pixel box of the newest frame, or None when the target is not visible.
        collided: the UAV collided (or left the area) during the step.
        lost: the target counts as lost on this step (the episode ends).
        width: frame width in pixels.
        height: frame height in pixels.
        cfg: thresholds and variant.

    Returns:
        (reward, case) with case one of ``REWARD_CASES``.
    """
    if collided:
        return float(cfg.collision_reward), "collision"
    if cfg.variant == "paper":
        return _paper_literal(bbox, lost=lost, width=width, height=height, cfg=cfg)
    if lost:
        return float(cfg.lost_reward), "lost"
    if bbox is None:
        return float(cfg.penalty_floor), "not_visible"
    x1, y1, x2, y2 = (float(v) for v in bbox)
    h = y2 - y1
    floor = cfg.penalty_floor
    if h > cfg.too_close_height_fraction * height:
        return max(floor, -h / height), "too_close"
    if h < cfg.too_far_height_fraction * height:
        return max(floor, -0.5 * cfg.too_far_height_fraction * height / max(h, 1e-6)), "too_far"
    d = math.hypot((x1 + x2) / 2.0 - width / 2.0, (y1 + y2) / 2.0 - height / 2.0)
    lo, hi = center_band(width, cfg.center_band_fraction)
    centred = x1 > lo and x2 < hi
    if cfg.variant == "paper-normalised":
        d_n = d / math.hypot(width / 2.0, height / 2.0)
        if centred:
            return min(1.0, cfg.normalised_distance_floor / max(d_n, 1e-12)), "centered"
        return max(floor, -d_n), "off_center"
    if centred:
        return 1.0 / (1.0 + d / cfg.center_distance_scale_px), "centered"
    return max(floor, -d / width), "off_center"


def _paper_literal(bbox: np.ndarray | None, *, lost: bool, width: int, height: int,
                   cfg: RewardConfig) -> tuple[float, str]:
    """Eq. (8) as printed: first matching case wins; no box (or lost) falls to "otherwise" = 0."""
    if bbox is None:
        return 0.0, "lost" if lost else "not_visible"
    x1, y1, x2, y2 = (float(v) for v in bbox)
    d = math.hypot((x1 + x2) / 2.0 - width / 2.0, (y1 + y2) / 2.0 - height / 2.0)
    lo, hi = center_band(width, cfg.center_band_fraction)
    if x1 > lo and x2 < hi:
        return 1.0 / max(d, 1.0), "centered"
    return -d, "off_center"  # x1 <= lo or x2 >= hi: every remaining box; the height cases are unreachable

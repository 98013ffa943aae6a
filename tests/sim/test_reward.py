"""One row per case of our reading of Eq. (8) (docs/paper-notes.md), plus the literal variant."""

import numpy as np
import pytest

from ldvrl_bench.sim import RewardConfig, compute_reward

W, H = 128, 72
CFG = RewardConfig()


def box(cx, cy, h, w=10.0):
    return np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], np.float32)


@pytest.mark.parametrize(
    ("bbox", "collided", "lost", "case", "lo", "hi"),
    [
        (box(64, 36, 12), True, False, "collision", -1.0, -1.0),
        (None, False, True, "lost", -1.0, -1.0),
        (None, False, False, "not_visible", -0.9, -0.9),
        (box(64, 36, 50), False, False, "too_close", -0.9, -0.5),  # h = 50 > 36
        (box(64, 36, 4), False, False, "too_far", -0.9, -0.5),  # h = 4 < 7.2
        (box(64, 36, 12), False, False, "centered", 0.999, 1.0),  # dead centre: reward 1
        (box(80, 36, 12), False, False, "centered", 0.49, 0.51),  # 16 px off: 1 / (1 + 1)
        (box(20, 36, 12), False, False, "off_center", -0.9, -0.3),  # x1 = 15 <= 32
        (box(100, 36, 12), False, False, "off_center", -0.9, -0.25),  # x2 = 105 >= 96
    ],
)
def test_reward_case_table(bbox, collided, lost, case, lo, hi):
    r, got = compute_reward(bbox, collided=collided, lost=lost, width=W, height=H, cfg=CFG)
    assert got == case
    assert lo <= r <= hi


def test_height_penalties_fire_even_when_centred():
    """The literal Eq. (8) never reaches them: our reading checks height before the x-cases."""
    r, case = compute_reward(box(64, 36, 40), collided=False, lost=False, width=W, height=H, cfg=CFG)
    assert case == "too_close" and r < 0


def test_every_step_is_bounded_and_collision_is_worst():
    rng = np.random.default_rng(0)
    worst_non_terminal = 0.0
    for _ in range(2000):
        x1, x2 = np.sort(rng.uniform(0, W, 2))
        y1, y2 = np.sort(rng.uniform(0, H, 2))
        r, _ = compute_reward(np.array([x1, y1, x2 + 0.5, y2 + 0.5]), collided=False, lost=False,
                              width=W, height=H, cfg=CFG)
        assert -0.9 <= r <= 1.0
        worst_non_terminal = min(worst_non_terminal, r)
    r_col, _ = compute_reward(None, collided=True, lost=False, width=W, height=H, cfg=CFG)
    assert r_col < worst_non_terminal


def test_band_width_is_configurable():
    b = box(64 + 20, 36, 12)  # x1 = 79, x2 = 89: inside a 50 % band, outside a 25 % band
    _, wide = compute_reward(b, collided=False, lost=False, width=W, height=H, cfg=CFG)
    _, narrow = compute_reward(b, collided=False, lost=False, width=W, height=H,
                               cfg=RewardConfig(center_band_fraction=0.25))
    assert (wide, narrow) == ("centered", "off_center")


def test_paper_literal_variant_reproduces_the_printed_problem():
    cfg = RewardConfig(variant="paper")
    # a far-off box costs tens of times a collision, and too-close boxes still get the x-case
    r_off, case = compute_reward(box(10, 36, 12), collided=False, lost=False, width=W, height=H, cfg=cfg)
    assert case == "off_center" and r_off < -30
    r_close, case = compute_reward(box(64, 36, 60), collided=False, lost=False, width=W, height=H, cfg=cfg)
    assert case == "centered" and r_close > 0

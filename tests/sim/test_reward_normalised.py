"""The third reward reading ("paper-normalised"): Eq. 8's shapes 1/d and -d on d_n = d / half-diagonal."""

import math

import numpy as np
import pytest

from ldvrl_bench.sim.config import RewardConfig
from ldvrl_bench.sim.reward import compute_reward

CFG = RewardConfig(variant="paper-normalised")
HALF_DIAG = math.hypot(64.0, 36.0)  # 73.4302 px on a 128 x 72 frame


def r(box):
    return compute_reward(None if box is None else np.array(box, np.float32), collided=False, lost=False,
                          width=128, height=72, cfg=CFG)


def test_centred_is_one_over_d_scaled_to_reach_one_at_the_floor():
    assert r([60, 26, 80, 46]) == (pytest.approx(0.05 * HALF_DIAG / 6.0), "centered")  # d = 6 px: 0.6119
    assert r([60, 26, 70, 46]) == (1.0, "centered")  # d = 1 px: d_n 0.014 < 0.05, capped at 1
    assert r([54, 26, 74, 46]) == (1.0, "centered")  # dead centre: no division by zero


def test_off_centre_is_minus_normalised_distance_down_to_the_floor():
    assert r([10, 26, 30, 46]) == (pytest.approx(-44.0 / HALF_DIAG), "off_center")  # -0.5992
    assert r([0, 0, 1, 8]) == (-0.9, "off_center")  # d_n 0.968: held at penalty_floor


def test_the_other_cases_keep_our_priorities():
    assert r([50, 10, 70, 50]) == (pytest.approx(-40 / 72), "too_close")
    assert r(None) == (-0.9, "not_visible")
    assert compute_reward(None, collided=True, lost=False, width=128, height=72, cfg=CFG) == (-1.0, "collision")
    assert compute_reward(None, collided=False, lost=True, width=128, height=72, cfg=CFG) == (-1.0, "lost")


def test_the_floor_is_checked():
    with pytest.raises(ValueError, match="normalised_distance_floor"):
        RewardConfig(variant="paper-normalised", normalised_distance_floor=0.0)
    assert RewardConfig().variant == "ldvrl"  # the default reading is unchanged

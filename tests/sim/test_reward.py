"""Our reading of Eq. (8) (docs/paper-notes.md, "Reward"), case by case, at and around every boundary.

Every expected value is worked out by hand in the comment beside it (never by calling the reward).
Defaults: W x H = 128 x 72; centre band x1 > 32 and x2 < 96; too close h > 36 px; too far h < 7.2 px;
centred 1 / (1 + d / 16); off-centre -d / 128; floor -0.9; collision and loss -1.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ldvrl_bench.sim import RewardConfig, compute_reward
from ldvrl_bench.sim.reward import center_band

W, H = 128, 72
CFG = RewardConfig()


def edges(x1, y1, x2, y2):
    return np.array([x1, y1, x2, y2], np.float32)


def box(cx, cy, h, w=10.0):
    """A box of height ``h`` and width ``w`` centred on (cx, cy)."""
    return edges(cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)


def reward(bbox, cfg=CFG, *, collided=False, lost=False, width=W, height=H):
    return compute_reward(bbox, collided=collided, lost=lost, width=width, height=height, cfg=cfg)


# ------------------------------------------------------------------------------------ terminal and missing
def test_collision_beats_everything_and_lost_beats_a_box():
    # distinct values so that the case priority is visible in the number, not only in the name
    cfg = RewardConfig(collision_reward=-1.0, lost_reward=-0.95, penalty_floor=-0.8)
    assert reward(box(64, 36, 12), cfg, collided=True, lost=True) == (-1.0, "collision")
    assert reward(None, cfg, collided=True) == (-1.0, "collision")
    assert reward(box(64, 36, 12), cfg, lost=True) == (-0.95, "lost")  # lost even with a centred box
    assert reward(None, cfg, lost=True) == (-0.95, "lost")
    assert reward(None, cfg) == (-0.8, "not_visible")  # the floor, not a fixed -0.9
    assert reward(None) == (-0.9, "not_visible")


# -------------------------------------------------------------------------------------------- too close
@pytest.mark.parametrize(("h", "want", "case"), [
    (36.0, 1.0, "centered"),  # h = 36 is not > 36: falls through to the (dead-centre) centred case, 1 / (1 + 0)
    (36.5, -36.5 / 72, "too_close"),  # -0.50694...
    (54.0, -0.75, "too_close"),  # -54 / 72
    (64.8, -0.9, "too_close"),  # -64.8 / 72 = -0.9: exactly the floor
    (70.0, -0.9, "too_close"),  # -70 / 72 = -0.972 -> floored
])
def test_too_close_at_and_around_its_threshold(h, want, case):
    r, got = reward(box(64, 36, h))
    assert got == case and r == pytest.approx(want, abs=1e-6)


# ---------------------------------------------------------------------------------------------- too far
@pytest.mark.parametrize(("h", "want", "case"), [
    (7.25, 1.0, "centered"),  # just above 7.2 (7.2 itself is not < 7.2 in exact arithmetic): centred, d = 0
    (7.0, -0.5 * 7.2 / 7.0, "too_far"),  # -0.514285...
    (6.0, -0.6, "too_far"),  # -0.5 * 7.2 / 6
    (5.0, -0.72, "too_far"),  # -0.5 * 7.2 / 5
    (4.0, -0.9, "too_far"),  # -0.5 * 7.2 / 4 = -0.9: exactly the floor
    (2.0, -0.9, "too_far"),  # -1.8 -> floored
])
def test_too_far_at_and_around_its_threshold(h, want, case):
    r, got = reward(box(64, 36, h))
    assert got == case and r == pytest.approx(want, abs=1e-6)


def test_a_zero_height_box_is_too_far_at_the_floor_not_a_division_by_zero():
    assert reward(edges(60, 36, 70, 36)) == (-0.9, "too_far")


def test_too_far_threshold_is_strict_where_it_is_exact_in_floating_point():
    # 7.2 px is not exact in float32/64; 0.125 x 64 = 8 px is: h = 8 is not < 8 (centred), h = 7.5 is too far
    cfg = RewardConfig(too_far_height_fraction=0.125)
    r, case = reward(edges(59, 28, 69, 36), cfg, height=64)  # centre (64, 32) = the frame centre: d = 0
    assert (r, case) == (1.0, "centered")
    r, case = reward(edges(59, 28, 69, 35.5), cfg, height=64)  # -0.5 * 8 / 7.5
    assert case == "too_far" and r == pytest.approx(-8 / 15)


def test_a_sub_pixel_box_in_a_tiny_frame_is_not_clamped_to_one_pixel():
    # 16 x 8 frame: too far below 0.8 px; h = 0.5 -> -0.5 * 0.8 / 0.5 = -0.8 (above the -0.9 floor)
    r, case = reward(edges(7, 3.75, 9, 4.25), width=16, height=8)
    assert case == "too_far" and r == pytest.approx(-0.8)


def test_height_cases_take_precedence_over_both_x_cases():
    # an off-centre box (x1 = 5 <= 32) that is too close / too far gets the height penalty, not -d / W
    r, case = reward(edges(5, 10, 15, 64))  # h = 54: -54 / 72
    assert case == "too_close" and r == pytest.approx(-0.75)
    r, case = reward(edges(5, 33, 15, 39))  # h = 6: -0.5 * 7.2 / 6
    assert case == "too_far" and r == pytest.approx(-0.6)


# ----------------------------------------------------------------------------------- centre band (x-cases)
@pytest.mark.parametrize(("bbox", "want", "case"), [
    # left edge: x1 > 32 is centred, x1 = 32 is not
    (edges(32.0, 30, 42.0, 42), -27 / 128, "off_center"),  # centre (37, 36): d = 27 -> -27 / 128
    (edges(32.5, 30, 42.5, 42), 16 / 42.5, "centered"),  # centre (37.5, 36): d = 26.5 -> 1 / (1 + 26.5/16)
    # right edge: x2 < 96 is centred, x2 = 96 is not
    (edges(86.0, 30, 96.0, 42), -27 / 128, "off_center"),  # centre (91, 36): d = 27
    (edges(85.5, 30, 95.5, 42), 16 / 42.5, "centered"),  # centre (90.5, 36): d = 26.5
    # a box wider than the band is off-centre even when centred on the frame: x1 = 30 <= 32
    (edges(30.0, 30, 98.0, 42), -0.0, "off_center"),  # d = 0 -> -0 / 128
])
def test_centre_band_edges_are_strict(bbox, want, case):
    r, got = reward(bbox)
    assert got == case and r == pytest.approx(want, abs=1e-6)


@pytest.mark.parametrize(("cx", "cy", "want"), [
    (64, 36, 1.0),  # d = 0
    (80, 36, 0.5),  # d = 16 = d0: 1 / (1 + 1)
    (76, 41, 16 / 29),  # d = hypot(12, 5) = 13: 1 / (1 + 13/16) = 16 / 29
    (52, 20, 16 / 36),  # d = hypot(12, 16) = 20: 1 / (1 + 20/16) = 16 / 36
])
def test_centred_reward_falls_with_distance_from_the_frame_centre(cx, cy, want):
    r, case = reward(box(cx, cy, 12))
    assert case == "centered" and r == pytest.approx(want, abs=1e-6)


@pytest.mark.parametrize(("cx", "cy", "want"), [
    (20, 36, -44 / 128),  # x1 = 15 <= 32; d = 44
    (100, 36, -36 / 128),  # x2 = 105 >= 96; d = 36
    (16, 4, -math.hypot(48, 32) / 128),  # d = 57.69 -> -0.4507
])
def test_off_centre_penalty_is_the_distance_over_the_width(cx, cy, want):
    r, case = reward(box(cx, cy, 8))
    assert case == "off_center" and r == pytest.approx(want, abs=1e-6)


def test_off_centre_penalty_is_floored():
    # a 16 x 72 frame: band (4, 12); box (0, 0, 2, 10): h = 10 in [7.2, 36]; x1 = 0 <= 4;
    # centre (1, 5), d = hypot(7, 31) = 31.78 -> -31.78 / 16 = -1.99 -> -0.9
    assert reward(edges(0, 0, 2, 10), width=16, height=72) == (-0.9, "off_center")
    # and just above the floor: 16 x 72, box (0, 31, 2, 41): centre (1, 36), d = 7 -> -7 / 16 = -0.4375
    r, case = reward(edges(0, 31, 2, 41), width=16, height=72)
    assert case == "off_center" and r == pytest.approx(-0.4375)


# ------------------------------------------------------------------------------------ non-default settings
def test_every_threshold_is_a_parameter_and_scales_with_the_frame():
    # 64 x 48 frame; band 0.25 -> (24, 40); too close h > 0.4 * 48 = 19.2; too far h < 0.2 * 48 = 9.6; d0 = 8
    cfg = RewardConfig(center_band_fraction=0.25, too_close_height_fraction=0.4, too_far_height_fraction=0.2,
                       center_distance_scale_px=8.0, penalty_floor=-0.7)
    assert center_band(64, 0.25) == (24.0, 40.0)
    r, case = reward(edges(25, 19, 35, 31), cfg, width=64, height=48)  # h = 12; centre (30, 25): d = hypot(2, 1)
    assert case == "centered" and r == pytest.approx(1 / (1 + math.sqrt(5) / 8))
    assert reward(edges(24, 19, 34, 31), cfg, width=64, height=48)[1] == "off_center"  # x1 = 24 = lo
    assert reward(edges(30, 19, 40, 31), cfg, width=64, height=48)[1] == "off_center"  # x2 = 40 = hi
    r, case = reward(edges(27, 14, 37, 34), cfg, width=64, height=48)  # h = 20 > 19.2: -20 / 48
    assert case == "too_close" and r == pytest.approx(-20 / 48)
    r, case = reward(edges(27, 20, 37, 28), cfg, width=64, height=48)  # h = 8 < 9.6: -0.5 * 9.6 / 8 = -0.6
    assert case == "too_far" and r == pytest.approx(-0.6)
    assert reward(edges(27, 22, 37, 26), cfg, width=64, height=48) == (-0.7, "too_far")  # -1.2 -> floor -0.7
    r, case = reward(edges(2, 19, 12, 31), cfg, width=64, height=48)  # centre (7, 25): d = hypot(25, 1)
    assert case == "off_center" and r == pytest.approx(-math.hypot(25, 1) / 64)


def test_band_width_is_configurable():
    b = box(64 + 20, 36, 12)  # x1 = 79, x2 = 89: inside a 50 % band (32, 96), outside a 25 % band (48, 80)
    r_wide, wide = reward(b)
    r_narrow, narrow = reward(b, RewardConfig(center_band_fraction=0.25))
    assert (wide, narrow) == ("centered", "off_center")
    assert r_wide == pytest.approx(16 / 36) and r_narrow == pytest.approx(-20 / 128)  # d = 20


# --------------------------------------------------------------------------------------- the paper variant
def test_paper_literal_variant_reproduces_the_printed_problem():
    cfg = RewardConfig(variant="paper")
    # first match in printed order, distances in pixels: a far-off box costs -d = -54, 54 collisions
    assert reward(box(10, 36, 12), cfg) == (-54.0, "off_center")
    # a too-close box (h = 60) still gets the x-case: centred at d = 4 -> 1 / 4
    assert reward(box(64, 40, 60), cfg) == (0.25, "centered")
    # 1 / max(d, 1): bounded at the centre
    assert reward(box(64, 36, 12), cfg) == (1.0, "centered")
    assert reward(box(64.5, 36, 12), cfg) == (1.0, "centered")  # d = 0.5 -> 1 / 1
    # no box: "otherwise" = 0, named by whether it is lost; a collision is still -1
    assert reward(None, cfg) == (0.0, "not_visible")
    assert reward(None, cfg, lost=True) == (0.0, "lost")
    assert reward(box(64, 36, 12), cfg, collided=True) == (-1.0, "collision")
    # the literal band is strict too: x1 = 32 and x2 = 96 are off-centre, d = 27
    assert reward(edges(32.0, 30, 42.0, 42), cfg) == (-27.0, "off_center")
    assert reward(edges(86.0, 30, 96.0, 42), cfg) == (-27.0, "off_center")
    assert reward(edges(85.5, 30, 95.5, 42), cfg) == (pytest.approx(1 / 26.5), "centered")  # d = 26.5


# ------------------------------------------------------------------------------------------------ bounds
_coord = st.floats(min_value=-20.0, max_value=150.0, allow_nan=False, width=32)


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(x1=_coord, x2=_coord, y1=_coord, y2=_coord,
       band=st.floats(0.1, 0.9), floor=st.floats(-0.99, -0.01), lost=st.booleans(),
       variant=st.sampled_from(["ldvrl", "paper-normalised"]))
def test_every_non_terminal_reward_lies_in_floor_to_one_and_terminal_ones_are_the_worst(x1, x2, y1, y2, band,
                                                                                         floor, lost, variant):
    """Both bounded readings (the literal "paper" one is unbounded by design)."""
    cfg = RewardConfig(variant=variant, center_band_fraction=band, penalty_floor=floor)
    b = edges(min(x1, x2), min(y1, y2), max(x1, x2), max(y1, y2))
    r, case = reward(b, cfg, lost=lost)
    if lost:
        assert (r, case) == (-1.0, "lost")
    else:
        assert floor <= r <= 1.0
        assert case in {"too_close", "too_far", "centered", "off_center"}
        assert (r > 0) == (case == "centered")  # only a centred box earns a positive reward

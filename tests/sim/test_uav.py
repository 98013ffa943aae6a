"""The UAV motion model: body-to-world rotation, yaw sign, first-order lag and the altitude ceiling, by hand."""

import math

import numpy as np
import pytest

from ldvrl_bench.sim.uav import UAVState, commanded_world_velocity, integrate, wrap_angle
from ldvrl_runtime.actions import VelocityCommand

C30, S30 = math.sqrt(3) / 2, 0.5  # cos / sin of 30 deg


@pytest.mark.parametrize(("cmd", "want_v", "want_w"), [
    # heading yaw = 30 deg (counter-clockwise from +x): forward = (cos, sin), right = (sin, -cos)
    (VelocityCommand(2.0, 0.0, 0.0, 0.0), (2 * C30, 2 * S30, 0.0), 0.0),
    (VelocityCommand(0.0, 2.0, 0.0, 0.0), (2 * S30, -2 * C30, 0.0), 0.0),
    (VelocityCommand(0.0, -2.0, 0.0, 0.0), (-2 * S30, 2 * C30, 0.0), 0.0),
    (VelocityCommand(0.0, 0.0, 1.5, 0.0), (0.0, 0.0, 1.5), 0.0),
    # yaw_right > 0 (clockwise from above) is a negative rate in the atan2 convention
    (VelocityCommand(0.0, 0.0, 0.0, 0.4), (0.0, 0.0, 0.0), -0.4),
    (VelocityCommand(1.0, 1.0, -1.0, -0.4), (C30 + S30, S30 - C30, -1.0), 0.4),
])
def test_body_command_to_world_velocity_at_30_degrees(cmd, want_v, want_w):
    v, w = commanded_world_velocity(cmd, math.radians(30))
    assert v == pytest.approx(want_v, abs=1e-12) and w == pytest.approx(want_w, abs=1e-12)


def test_integrate_with_an_ideal_response_moves_exactly_the_command():
    s = UAVState(position=np.array([1.0, 2.0, 3.0]), yaw=math.pi / 2)  # facing +y: right is +x
    integrate(s, VelocityCommand(0.0, 2.0, 0.0, math.pi), dt=0.1, tau_v=0.0, tau_yaw=0.0, ceiling=10.0)
    # velocity set first, then position: x += 2 * 0.1; yaw: pi/2 - pi * 0.1 = 0.4 pi
    assert s.position == pytest.approx([1.2, 2.0, 3.0]) and s.velocity == pytest.approx([2.0, 0.0, 0.0])
    assert s.yaw == pytest.approx(0.4 * math.pi) and s.yaw_rate == pytest.approx(-math.pi)


def test_integrate_lags_by_one_minus_exp_of_dt_over_tau():
    s = UAVState()
    integrate(s, VelocityCommand(1.0, 0.0, 0.0, 1.0), dt=0.1, tau_v=0.5, tau_yaw=0.2, ceiling=10.0)
    av, aw = 1 - math.exp(-0.2), 1 - math.exp(-0.5)  # 0.1812692, 0.3934693
    assert s.velocity == pytest.approx([av, 0.0, 0.0]) and s.position == pytest.approx([0.1 * av, 0.0, 0.0])
    assert s.yaw_rate == pytest.approx(-aw) and s.yaw == pytest.approx(-0.1 * aw)


def test_the_ceiling_holds_the_uav_and_stops_its_climb_but_not_its_descent():
    s = UAVState(position=np.array([0.0, 0.0, 9.95]))
    integrate(s, VelocityCommand(0.0, 0.0, 1.0, 0.0), dt=0.1, tau_v=0.0, tau_yaw=0.0, ceiling=10.0)
    assert s.position[2] == 10.0 and s.velocity[2] == 0.0  # 9.95 + 0.1 capped; climb rate zeroed
    integrate(s, VelocityCommand(0.0, 0.0, -1.0, 0.0), dt=0.1, tau_v=0.0, tau_yaw=0.0, ceiling=10.0)
    assert s.position[2] == pytest.approx(9.9) and s.velocity[2] == -1.0


@pytest.mark.parametrize(("a", "want"), [(0.0, 0.0), (math.pi, math.pi), (math.pi / 3, math.pi / 3),
                                         (3 * math.pi / 2, -math.pi / 2), (-5 * math.pi / 2, -math.pi / 2),
                                         (7.0, 7.0 - 2 * math.pi)])
def test_wrap_angle_to_minus_pi_pi(a, want):
    assert wrap_angle(a) == pytest.approx(want, abs=1e-12)


def test_wrap_angle_of_minus_pi_is_a_half_turn():
    # atan2(sin(-pi), cos(-pi)) = atan2(-1.2e-16, -1) = -pi: the docstring's "(-pi, pi]" is off by that one
    # point, which changes no heading (only cos/sin of the yaw are used)
    assert abs(wrap_angle(-math.pi)) == pytest.approx(math.pi, abs=1e-12)


def test_forward_is_the_unit_heading():
    assert UAVState(yaw=math.radians(30)).forward() == pytest.approx([C30, S30, 0.0])

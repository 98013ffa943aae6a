"""The UAV's motion model: a kinematic multirotor with a first-order velocity response.

What is modelled: a velocity-commanded multirotor that can hover. Each axis of the world-frame
velocity (and the yaw rate) follows its set-point with a first-order lag ``dv/dt = (v_cmd - v) / tau``
(tau ~0.7 s was fitted from PyFlyt's QuadX step response; tau = 0 gives an ideal response). The body
is posed kinematically each integration step; collisions come from PyBullet contact queries.

What is not modelled: attitude dynamics (roll/pitch tilt with acceleration, which also tilts the
camera), rotor thrust limits, drag, wind, battery, sensor noise and camera motion blur.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ldvrl_runtime.actions import VelocityCommand


def wrap_angle(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


@dataclass
class UAVState:
    """Position (m), yaw (rad, atan2 convention: 0 = +x, counter-clockwise positive), world velocity."""

    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_rate: float = 0.0

    def forward(self) -> np.ndarray:
        """Unit vector of the camera's horizontal heading."""
        return np.array([math.cos(self.yaw), math.sin(self.yaw), 0.0])


def commanded_world_velocity(cmd: VelocityCommand, yaw: float) -> tuple[np.ndarray, float]:
    """Body-frame command -> (world velocity set-point, yaw-rate set-point in atan2 convention)."""
    c, s = math.cos(yaw), math.sin(yaw)
    # right of heading (c, s) is (s, -c)
    v = np.array([cmd.forward * c + cmd.right * s, cmd.forward * s - cmd.right * c, cmd.up])
    return v, -cmd.yaw_right


def integrate(state: UAVState, cmd: VelocityCommand, dt: float, tau_v: float, tau_yaw: float,
              ceiling: float) -> None:
    """Advance ``state`` by ``dt`` under ``cmd`` (in place), keeping it under the ``ceiling``."""
    v_cmd, w_cmd = commanded_world_velocity(cmd, state.yaw)
    av = 1.0 if tau_v <= 0 else 1.0 - math.exp(-dt / tau_v)
    aw = 1.0 if tau_yaw <= 0 else 1.0 - math.exp(-dt / tau_yaw)
    state.velocity += av * (v_cmd - state.velocity)
    state.yaw_rate += aw * (w_cmd - state.yaw_rate)
    state.position += state.velocity * dt
    state.yaw = wrap_angle(state.yaw + state.yaw_rate * dt)
    if state.position[2] > ceiling:  # the altitude band's ceiling is a geofence, like a flight controller's
        state.position[2] = ceiling
        state.velocity[2] = min(state.velocity[2], 0.0)

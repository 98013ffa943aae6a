"""The action table: paper Table 1, defined once for the simulator, training and the runtime."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from enum import IntEnum
from typing import NamedTuple


class Action(IntEnum):
    """The eight discrete actions of paper Table 1, with their integer ids."""

    MOVE_RIGHT = 0
    MOVE_LEFT = 1
    TURN_RIGHT = 2
    TURN_LEFT = 3
    MOVE_UP = 4
    MOVE_DOWN = 5
    MOVE_FORWARD = 6
    HOVER = 7


N_ACTIONS = len(Action)
#: Each action's mirror image across the camera's vertical centre line, indexed by id: right and left swap,
#: up, down, forward and hover map to themselves. What a left-right mirrored world asks of the UAV
#: (the mirror-symmetric Q-network, ``ldvrl_bench.agents.networks.QNetwork``, reads Q-values through it).
MIRRORED_ACTION: tuple[int, ...] = tuple(int(m) for m in (
    Action.MOVE_LEFT, Action.MOVE_RIGHT, Action.TURN_LEFT, Action.TURN_RIGHT,
    Action.MOVE_UP, Action.MOVE_DOWN, Action.MOVE_FORWARD, Action.HOVER))
#: Paper spelling of each action, indexed by id (Table 1).
ACTION_NAMES: tuple[str, ...] = (
    "MoveRight",
    "MoveLeft",
    "TurnRight",
    "TurnLeft",
    "MoveUp",
    "MoveDown",
    "MoveForward",
    "Hover",
)


class VelocityCommand(NamedTuple):
    """A body-frame velocity set-point, what a flight controller's offboard mode takes.

    Attributes:
        forward: m/s along the camera's optical axis (projected on the horizontal plane).
        right: m/s to the vehicle's right.
        up: m/s upwards.
        yaw_right: rad/s, positive turns clockwise seen from above (to the right).
    """

    forward: float
    right: float
    up: float
    yaw_right: float


@dataclass(frozen=True)
class ActionSpeeds:
    """Magnitudes applied by each action; the paper says only "a fixed velocity and duration".

    Attributes:
        horizontal_mps: speed of MoveForward / MoveRight / MoveLeft.
        vertical_mps: speed of MoveUp / MoveDown.
        yaw_rate_dps: turn rate of TurnRight / TurnLeft in degrees per second.
    """

    horizontal_mps: float = 2.0
    vertical_mps: float = 1.0
    yaw_rate_dps: float = 45.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"ActionSpeeds.{name} must be a positive finite number, got {value!r}")

    def command(self, action: int) -> VelocityCommand:
        """Map an action id to its velocity command.

        Args:
            action: integer id in [0, 7] (numpy integers accepted).

        Returns:
            The body-frame velocity command of that action.

        Raises:
            ValueError: if ``action`` is not an integer in range.
        """
        a = validate_action(action)
        h, v, w = self.horizontal_mps, self.vertical_mps, math.radians(self.yaw_rate_dps)
        table = {
            Action.MOVE_RIGHT: VelocityCommand(0.0, h, 0.0, 0.0),
            Action.MOVE_LEFT: VelocityCommand(0.0, -h, 0.0, 0.0),
            Action.TURN_RIGHT: VelocityCommand(0.0, 0.0, 0.0, w),
            Action.TURN_LEFT: VelocityCommand(0.0, 0.0, 0.0, -w),
            Action.MOVE_UP: VelocityCommand(0.0, 0.0, v, 0.0),
            Action.MOVE_DOWN: VelocityCommand(0.0, 0.0, -v, 0.0),
            Action.MOVE_FORWARD: VelocityCommand(h, 0.0, 0.0, 0.0),
            Action.HOVER: VelocityCommand(0.0, 0.0, 0.0, 0.0),
        }
        return table[Action(a)]


def validate_action(action: object) -> int:
    """Return ``action`` as a Python int, or raise a clear ValueError.

    Accepts Python and numpy integers (and 0-d integer arrays); rejects bools, floats, strings and
    anything outside [0, 7].
    """
    try:
        import numpy as np

        if isinstance(action, np.ndarray) and action.ndim == 0:
            action = action.item()
        is_int = isinstance(action, (int, np.integer)) and not isinstance(action, (bool, np.bool_))
    except ImportError:  # pragma: no cover - numpy is a base dependency
        is_int = isinstance(action, int) and not isinstance(action, bool)
    if not is_int:
        raise ValueError(f"action must be an integer in [0, {N_ACTIONS - 1}], got {action!r}")
    a = int(action)  # type: ignore[call-overload]
    if not 0 <= a < N_ACTIONS:
        raise ValueError(f"action must be an integer in [0, {N_ACTIONS - 1}], got {a}")
    return a

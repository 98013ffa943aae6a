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


#: The hard ceiling of every speed envelope: no ``--max-*`` value and no model file can lift it. A tracker flies
#: within metres of a moving person and obstacles; 5 m/s horizontal is 2.5x the shipped table (and above the
#: fastest target speed of the suite, 2.5 m/s), 2 m/s vertical is PX4's default climb limit (``MPC_Z_V_AUTO_UP``
#: is 3 m/s; the slower descent limit of 1 m/s is not ours to enforce), 90 deg/s is twice the shipped turn rate.
SPEED_CEILING = ActionSpeeds(horizontal_mps=5.0, vertical_mps=2.0, yaw_rate_dps=90.0)


@dataclass(frozen=True)
class SpeedEnvelope:
    """The operator's limits on what a vehicle is commanded (``ldvrl-run --max-horizontal-mps`` ...).

    The defaults are the shipped model's table (:class:`ActionSpeeds` defaults); no field may exceed
    :data:`SPEED_CEILING`. A model whose table exceeds the ceiling is refused at load
    (:meth:`check_model`); a command beyond the envelope is clamped by the sink (:meth:`clamp`) and counted.

    Attributes:
        max_horizontal_mps: the largest horizontal speed, the norm of (forward, right).
        max_vertical_mps: the largest |up|.
        max_yaw_rate_dps: the largest |yaw rate| in degrees per second.
    """

    max_horizontal_mps: float = ActionSpeeds.horizontal_mps
    max_vertical_mps: float = ActionSpeeds.vertical_mps
    max_yaw_rate_dps: float = ActionSpeeds.yaw_rate_dps

    def __post_init__(self) -> None:
        for name, limit in zip(_ENVELOPE_OPTIONS, _ceilings(), strict=True):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value)
                                               and 0 < value <= limit):
                raise ValueError(f"{_ENVELOPE_OPTIONS[name]} must be a number in (0, {limit:g}] (the hard "
                                 f"ceiling), got {value!r}")

    def check_model(self, speeds: ActionSpeeds, what: str) -> list[str]:
        """Refuse a table beyond the hard ceiling; return what the envelope will clamp (empty: nothing).

        Raises:
            ValueError: a field of ``speeds`` exceeds :data:`SPEED_CEILING`, naming it, ``what`` (the
                model file) and the ceiling.
        """
        clamped = []
        for (field, option), limit in zip(_SPEED_OPTIONS.items(), _ceilings(), strict=True):
            value = getattr(speeds, field)
            if value > limit:
                raise ValueError(f"{what}: its action table's {field} is {value:g}, beyond the hard ceiling "
                                 f"{limit:g} that no {option} can lift; this model is not flown")
            mine = getattr(self, _SPEED_TO_ENVELOPE[field])
            if value > mine:
                clamped.append(f"{field} {value:g} -> {option} {mine:g}")
        return clamped

    def clamp(self, command: VelocityCommand) -> VelocityCommand:
        """``command`` within the envelope: horizontal velocity scaled to its limit, up and yaw rate clipped
        (a component that is not a finite number becomes 0)."""
        f, r, u, w = (float(x) if math.isfinite(x) else 0.0 for x in command)
        h = math.hypot(f, r)
        if h > self.max_horizontal_mps:
            f, r = f * self.max_horizontal_mps / h, r * self.max_horizontal_mps / h
        u = max(-self.max_vertical_mps, min(self.max_vertical_mps, u))
        wmax = math.radians(self.max_yaw_rate_dps)
        w = max(-wmax, min(wmax, w))
        return VelocityCommand(f, r, u, w)

    def contains(self, command: VelocityCommand) -> bool:
        """Whether ``command`` is within the envelope (what :meth:`clamp` leaves unchanged)."""
        return self.clamp(command) == command

    def describe(self) -> dict[str, float]:
        return asdict(self)


#: Envelope field -> its ``ldvrl-run`` option.
_ENVELOPE_OPTIONS = {"max_horizontal_mps": "--max-horizontal-mps", "max_vertical_mps": "--max-vertical-mps",
                     "max_yaw_rate_dps": "--max-yaw-rate-dps"}
#: ActionSpeeds field -> the option that limits it.
_SPEED_OPTIONS = {"horizontal_mps": "--max-horizontal-mps", "vertical_mps": "--max-vertical-mps",
                  "yaw_rate_dps": "--max-yaw-rate-dps"}
_SPEED_TO_ENVELOPE = dict(zip(_SPEED_OPTIONS, _ENVELOPE_OPTIONS, strict=True))


def _ceilings() -> tuple[float, float, float]:
    return SPEED_CEILING.horizontal_mps, SPEED_CEILING.vertical_mps, SPEED_CEILING.yaw_rate_dps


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

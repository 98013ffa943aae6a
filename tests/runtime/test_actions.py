"""The action table (paper Table 1): ids, names, and each action's body-frame velocity, sign by sign."""

import math

import numpy as np
import pytest

from ldvrl_runtime.actions import ACTION_NAMES, N_ACTIONS, Action, ActionSpeeds, VelocityCommand, validate_action


def test_ids_and_paper_names_are_table_1():
    assert N_ACTIONS == 8
    assert [(a.name, int(a)) for a in Action] == [
        ("MOVE_RIGHT", 0), ("MOVE_LEFT", 1), ("TURN_RIGHT", 2), ("TURN_LEFT", 3),
        ("MOVE_UP", 4), ("MOVE_DOWN", 5), ("MOVE_FORWARD", 6), ("HOVER", 7)]
    assert ACTION_NAMES == ("MoveRight", "MoveLeft", "TurnRight", "TurnLeft", "MoveUp", "MoveDown", "MoveForward",
                            "Hover")


# Non-default speeds so that each magnitude is told apart: 3 m/s horizontal, 0.5 m/s vertical, 90 deg/s.
SPEEDS = ActionSpeeds(horizontal_mps=3.0, vertical_mps=0.5, yaw_rate_dps=90.0)


@pytest.mark.parametrize(("action", "want"), [
    # (forward m/s, right m/s, up m/s, yaw_right rad/s); yaw_right > 0 turns clockwise seen from above
    (Action.MOVE_RIGHT, (0.0, 3.0, 0.0, 0.0)),
    (Action.MOVE_LEFT, (0.0, -3.0, 0.0, 0.0)),
    (Action.TURN_RIGHT, (0.0, 0.0, 0.0, math.pi / 2)),  # 90 deg/s = pi/2 rad/s
    (Action.TURN_LEFT, (0.0, 0.0, 0.0, -math.pi / 2)),
    (Action.MOVE_UP, (0.0, 0.0, 0.5, 0.0)),
    (Action.MOVE_DOWN, (0.0, 0.0, -0.5, 0.0)),
    (Action.MOVE_FORWARD, (3.0, 0.0, 0.0, 0.0)),
    (Action.HOVER, (0.0, 0.0, 0.0, 0.0)),
])
def test_each_action_commands_its_body_frame_velocity(action, want):
    cmd = SPEEDS.command(int(action))
    assert isinstance(cmd, VelocityCommand)
    assert tuple(cmd) == pytest.approx(want, abs=1e-12)
    assert (cmd.forward, cmd.right, cmd.up, cmd.yaw_right) == tuple(cmd)  # the field order of the docs


def test_default_speeds_are_the_documented_ones():
    # 2 m/s horizontal, 1 m/s vertical, 45 deg/s = pi/4 rad/s (docs/paper-notes.md, "Speeds")
    d = ActionSpeeds()
    assert d.command(6) == (2.0, 0.0, 0.0, 0.0) and d.command(4) == (0.0, 0.0, 1.0, 0.0)
    assert d.command(2).yaw_right == pytest.approx(math.pi / 4)


@pytest.mark.parametrize("good", [0, 7, np.int64(3), np.int32(5), np.array(6), np.uint8(1)])
def test_integer_actions_are_accepted_as_python_ints(good):
    a = validate_action(good)
    assert type(a) is int and a == int(good)


@pytest.mark.parametrize("bad", [8, -1, 1.5, 2.0, "6", True, np.bool_(True), None, np.array([1, 2]),
                                 np.float32(3.0)])
def test_anything_else_is_a_value_error_naming_the_range(bad):
    with pytest.raises(ValueError, match=r"^action must be an integer in \[0, 7\], got "):
        validate_action(bad)
    with pytest.raises(ValueError, match=r"action must be an integer in \[0, 7\]"):
        ActionSpeeds().command(bad)


@pytest.mark.parametrize(("field", "value"), [("horizontal_mps", 0.0), ("vertical_mps", -1.0),
                                              ("yaw_rate_dps", float("inf")), ("horizontal_mps", float("nan")),
                                              ("vertical_mps", "1")])
def test_speeds_must_be_positive_and_finite(field, value):
    with pytest.raises(ValueError, match=rf"^ActionSpeeds\.{field} must be a positive finite number, got "):
        ActionSpeeds(**{field: value})

"""tools/fast_target_diagnosis.py: how lost episodes ended, and the flags it refuses."""

from __future__ import annotations

import math

import pytest
from tool_module import load_tool

ftd = load_tool("fast_target_diagnosis")


def test_the_approach_summary_averages_the_lost_episodes_by_hand():
    # two lost episodes: 5 of 5 and 2 of 5 last steps MoveForward, 3.3 m and 4.1 m, boxes 26 and 17 px tall
    summary = ftd._approach_summary([(1.0, 3.3, 26.0), (0.4, 4.1, 17.0)])
    assert summary == {"episodes": 2, "move_forward_share_last5": 0.7, "distance_5_steps_before_m": 3.7,
                       "box_height_5_steps_before_px": 21.5}
    assert ftd._approach_summary([]) is None


def test_an_episode_lost_within_5_steps_has_no_distance_before_and_is_left_out_of_that_mean():
    summary = ftd._approach_summary([(1.0, math.nan, 30.0), (0.0, 6.0, 10.0)])
    assert summary["distance_5_steps_before_m"] == 6.0 and summary["box_height_5_steps_before_px"] == 20.0


@pytest.mark.parametrize(("argv", "says"), [
    (["m.pt", "1.0", "5", "--condition", "beams"], "--condition 'beams' is not a suite condition"),
    (["m.pt", "1.0", "5", "--split", "test8"], "--split 'test8' is not a validation split"),
])
def test_bad_flags_are_refused_in_one_line_before_anything_flies(argv, says):
    with pytest.raises(SystemExit, match=says):
        ftd.main(argv)

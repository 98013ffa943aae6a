"""tools/deployment_checks.py: the episode-by-episode comparison of ldvrl-run with evaluate, and the cost ratio."""

from __future__ import annotations

import pytest
from tool_module import load_tool

dc = load_tool("deployment_checks")


def _ep(seed, outcome="success", length=50, ret=28.0, decisions=50):
    return {"env_seed": seed, "outcome": outcome, "length": length, "return": ret, "decisions": decisions}


def test_compare_matches_episodes_by_env_seed_and_counts_what_differs():
    run = [_ep(1, ret=30.0), _ep(3, outcome="lost", length=12, ret=-9.5, decisions=12), _ep(5, ret=27.25)]
    # evaluate lists them in another order; seed 3 ends otherwise, seed 5's return differs by 0.25
    ev = [_ep(5, ret=27.0), _ep(1, ret=30.0), _ep(3, outcome="collision", length=11, ret=-9.5)]
    cmp = dc.compare_episodes(run, ev)
    assert (cmp["episodes"], cmp["same_outcome"], cmp["same_length"]) == (3, 2, 2)
    assert cmp["max_abs_return_diff"] == pytest.approx(0.25)
    assert cmp["decisions"] == 112  # 50 + 12 + 50: ldvrl-run's decisions
    assert [r["env_seed"] for r in cmp["per_episode"]] == [1, 3, 5]


def test_compare_refuses_two_runs_of_other_episodes():
    with pytest.raises(ValueError, match=r"other episodes: env seeds \[1, 3\] vs \[1, 5\]"):
        dc.compare_episodes([_ep(1), _ep(3)], [_ep(1), _ep(5)])


def test_the_cost_ratio_is_the_ratio_of_the_medians():
    # medians 1.0 (single) and 6.0 (ensemble); a mean of ratios would give another number
    assert dc.ratio_of_medians([0.5, 1.0, 4.0], [6.0, 5.0, 7.5]) == pytest.approx(6.0)

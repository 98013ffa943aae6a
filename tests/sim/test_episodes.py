"""THE episode runner and the one baseline factory."""

import numpy as np
import pytest

from ldvrl_bench.agents.baselines import RandomPolicy, ServoPolicy, make_policy
from ldvrl_bench.sim.envs import make_env
from ldvrl_bench.sim.episodes import run_episode, run_episodes


class CountingEnv:
    """Episodes of exactly 3 steps; reward = the action; outcome "lost" at the end."""

    def reset(self, *, seed=None, options=None):
        self.t, self.seed = 0, seed
        return {"t": np.array(0)}, {}

    def step(self, action):
        self.t += 1
        done = self.t == 3
        return {"t": np.array(self.t)}, float(action), done, False, {"outcome": "lost" if done else "running"}


def test_run_episode_records_and_stops():
    env = CountingEnv()
    seen = []
    rec = run_episode(env, lambda o: 2, 7, on_reset=lambda o: seen.append(int(o["t"])),
                      on_step=lambda s: seen.append((s.t, s.action, s.reward)))
    assert env.seed == 7 and seen == [0, (1, 2, 2.0), (2, 2, 2.0), (3, 2, 2.0)]
    assert rec == {"env_seed": 7, "length": 3, "return": 6.0, "outcome": "lost", "success": False,
                   "collision": False, "lost": True, "ended": True}
    stopped = run_episode(env, lambda o: 1, 0, on_step=lambda s: s.t == 2)
    assert (stopped["length"], stopped["ended"], stopped["outcome"]) == (2, False, "running")
    resets = []
    recs = run_episodes(lambda o: 0, env, [1, 2], reset=lambda: resets.append(1))
    assert [r["env_seed"] for r in recs] == [1, 2] and resets == [1, 1]


def test_make_policy_is_the_one_baseline_factory():
    toy = make_env("toy", {}, "depth")
    servo = make_policy("servo", env=toy)
    assert isinstance(servo, ServoPolicy) and (servo.width, servo.height) == (64, 36)  # the toy frame
    assert (make_policy("servo").width, make_policy("servo").height) == (128, 72)
    assert isinstance(make_policy("random", seed=3), RandomPolicy)
    seeds = [2 * i + 1 for i in range(20)]
    succ = np.mean([r["success"] for r in run_episodes(servo, toy, seeds, servo.reset)])
    assert succ >= 0.9  # the servo tracks the toy target (random play: ~15%)
    with pytest.raises(ValueError, match="random"):
        make_policy("greedy")

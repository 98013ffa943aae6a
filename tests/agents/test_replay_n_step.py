"""n-step returns from the replay (``ReplayBuffer(n_step=N, gamma=g)``), against sums worked out by hand.

Observations encode (episode, step) in their box (x1 = episode, y1 = step), so the bootstrap state of
every sampled transition can be read back off ``next_bbox``.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ldvrl_bench.agents.replay import ReplayBuffer
from ldvrl_runtime.frames import FrameSpec

SPEC = FrameSpec(width=16, height=8, n_frames=2)


def obs(episode: int, step: int) -> dict[str, np.ndarray]:
    depth = np.full((SPEC.n_frames, SPEC.height, SPEC.width), float(step % 20), np.float32)
    return {"depth_frames": depth, "bounding_box": np.array([episode, step, episode + 1, step + 1], np.float32)}


def episode_step(bbox: np.ndarray) -> list[tuple[int, int]]:
    return [(round(float(b[0]) * SPEC.width), round(float(b[1]) * SPEC.height)) for b in bbox]


def three_episodes(rb: ReplayBuffer) -> None:
    """A: rewards 1, 2, 4, 8, terminal at its 4th step. B: rewards 1, 1, truncated (time limit) after
    its 2nd. C: rewards 10, 20, still running."""
    rb.start_episode(obs(0, 0))
    for t, r in enumerate([1.0, 2.0, 4.0, 8.0], start=1):
        rb.add(0, r, t == 4, obs(0, t))
    rb.start_episode(obs(1, 0))
    rb.add(0, 1.0, False, obs(1, 1))
    rb.add(0, 1.0, False, obs(1, 2), truncated=True)
    rb.start_episode(obs(2, 0))
    rb.add(0, 10.0, False, obs(2, 1))
    rb.add(0, 20.0, False, obs(2, 2))


def test_three_step_returns_by_hand():
    rb = ReplayBuffer(100, SPEC, n_step=3, gamma=0.5)
    three_episodes(rb)
    b = rb.get(rb.transition_indices())
    # A t0: 1 + 0.5*2 + 0.25*4 = 3 (k=3, s' = A step 3, not terminal)
    # A t1: 2 + 0.5*4 + 0.25*8 = 6 (k=3, s' = A step 4, terminal)
    # A t2: 4 + 0.5*8 = 8 (k=2: stops at the terminal), A t3: 8 (k=1)
    # B t0: 1 + 0.5*1 = 1.5 (k=2: the episode ended by time limit, bootstrap from B step 2), B t1: 1 (k=1)
    # C t0: 10 + 0.5*20 = 20 (k=2: the newest stored step), C t1: 20 (k=1)
    assert b.rewards.tolist() == [3.0, 6.0, 8.0, 8.0, 1.5, 1.0, 20.0, 20.0]
    assert b.discounts is not None
    assert b.discounts.tolist() == [0.125, 0.125, 0.25, 0.5, 0.25, 0.5, 0.25, 0.5]
    assert b.terminated.tolist() == [0, 1, 1, 1, 0, 0, 0, 0]
    assert episode_step(b.next_bbox) == [(0, 3), (0, 4), (0, 4), (0, 4), (1, 2), (1, 2), (2, 2), (2, 2)]
    assert episode_step(b.bbox) == [(0, 0), (0, 1), (0, 2), (0, 3), (1, 0), (1, 1), (2, 0), (2, 1)]
    np.testing.assert_allclose(b.next_frames[:, 0, 0, 0], np.array([3, 4, 4, 4, 2, 2, 2, 2]) / 20, atol=1 / 510)


def test_the_open_episodes_sum_grows_as_steps_arrive():
    rb = ReplayBuffer(100, SPEC, n_step=3, gamma=0.5)
    three_episodes(rb)
    c0 = rb.transition_indices()[6]
    rb.add(0, 40.0, False, obs(2, 3))
    b = rb.get(np.array([c0]))
    # C t0 now has all 3 steps: 10 + 0.5*20 + 0.25*40 = 30, bootstrap from C step 3 with 0.5^3
    assert b.rewards.tolist() == [30.0] and b.discounts.tolist() == [0.125]
    assert episode_step(b.next_bbox) == [(2, 3)]


def test_a_success_stored_as_not_terminal_still_ends_the_sum():
    """``success_is_terminal=False`` stores the episode's last step as not terminal; the next reset starts a
    fresh slot, so the sum stops there and bootstraps from that episode's last state."""
    rb = ReplayBuffer(100, SPEC, n_step=4, gamma=1.0)
    rb.start_episode(obs(0, 0))
    rb.add(0, 1.0, False, obs(0, 1))
    rb.add(0, 2.0, False, obs(0, 2))  # the episode ended here (a success not stored as terminal)
    rb.start_episode(obs(1, 0))
    rb.add(0, 100.0, False, obs(1, 1))
    b = rb.get(rb.transition_indices())
    assert b.rewards.tolist() == [3.0, 2.0, 100.0]  # 1 + 2, never + 100
    assert episode_step(b.next_bbox) == [(0, 2), (0, 2), (1, 1)]
    assert b.discounts.tolist() == [1.0, 1.0, 1.0]


def test_n_step_1_is_the_one_step_batch():
    one, plain = ReplayBuffer(100, SPEC, n_step=1, gamma=0.5), ReplayBuffer(100, SPEC)
    three_episodes(one)
    three_episodes(plain)
    a, b = one.get(one.transition_indices()), plain.get(plain.transition_indices())
    assert a.discounts is None and b.discounts is None
    assert a.rewards.tolist() == [1.0, 2.0, 4.0, 8.0, 1.0, 1.0, 10.0, 20.0]
    for name in ("frames", "bbox", "rewards", "terminated", "next_frames", "next_bbox", "actions"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_the_sum_stops_at_the_newest_transition_after_the_ring_wraps():
    # capacity 5: 8 transitions of one episode keep the newest 5 (rewards 4..8); the ring has wrapped
    rb = ReplayBuffer(5, SPEC, obs_slots=40, n_step=3, gamma=0.5)
    rb.start_episode(obs(0, 0))
    for t in range(1, 9):
        rb.add(0, float(t), False, obs(0, t))
    b = rb.get(rb.transition_indices())
    # 4 + 0.5*5 + 0.25*6 = 8, 5 + 3 + 1.75 = 9.75, 6 + 3.5 + 2 = 11.5, 7 + 4 = 11 (k=2), 8 (k=1)
    assert b.rewards.tolist() == [8.0, 9.75, 11.5, 11.0, 8.0]
    assert b.discounts.tolist() == [0.125, 0.125, 0.125, 0.25, 0.5]
    assert episode_step(b.next_bbox) == [(0, 6), (0, 7), (0, 8), (0, 8), (0, 8)]


@settings(max_examples=60, deadline=None)
@given(ends=st.lists(st.tuples(st.integers(1, 7), st.sampled_from(["terminal", "truncated", "open"])),
                     min_size=1, max_size=12),
       n_step=st.integers(2, 5), capacity=st.integers(3, 30), gamma=st.sampled_from([0.5, 0.9, 1.0]))
def test_every_live_transition_matches_a_sum_over_its_own_episode(ends, n_step, capacity, gamma):
    """Against a reference that walks the list of added transitions by episode id (not by slot)."""
    rb = ReplayBuffer(capacity, SPEC, obs_slots=capacity + 3, n_step=n_step, gamma=gamma)
    added: list[tuple[int, int, float, bool]] = []  # (episode, step of s', reward, terminal)
    for ep, (length, end) in enumerate(ends):
        rb.start_episode(obs(ep, 0))
        for t in range(1, length + 1):
            last = t == length
            r = float(10 * ep + t)
            rb.add(0, r, last and end == "terminal", obs(ep, t), truncated=last and end == "truncated")
            added.append((ep, t, r, last and end == "terminal"))
        if end == "open":  # an episode left open is abandoned by the next start_episode
            pass
    live = added[len(added) - len(rb):]
    b = rb.get(rb.transition_indices())
    for i, (ep, t, r, term) in enumerate(live):
        j, total, k, done = len(added) - len(rb) + i, r, 1, term
        while k < n_step and not done and j + k < len(added) and added[j + k][0] == ep:
            total += gamma ** k * added[j + k][2]
            done = added[j + k][3]
            k += 1
        assert b.rewards[i] == pytest.approx(total, rel=1e-6)
        assert b.discounts[i] == pytest.approx(gamma ** k, rel=1e-6)
        assert b.terminated[i] == float(done)
        assert episode_step(b.next_bbox[i:i + 1]) == [(ep, t + k - 1)]


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"n_step": 0, "gamma": 0.9}, r"^ReplayBuffer n_step must be an integer >= 1, got 0$"),
    ({"n_step": 2.0, "gamma": 0.9}, r"^ReplayBuffer n_step must be an integer >= 1, got 2\.0$"),
    ({"n_step": 3}, r"^ReplayBuffer with n_step=3 needs a discount gamma in \[0, 1\], got None$"),
    ({"n_step": 3, "gamma": 1.5}, r"^ReplayBuffer with n_step=3 needs a discount gamma in \[0, 1\], got 1\.5$"),
])
def test_bad_n_step_settings_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ReplayBuffer(10, SPEC, **kwargs)

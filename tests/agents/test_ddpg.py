import copy

import numpy as np
import pytest
import torch

from ldvrl_bench.agents.common import soft_update
from ldvrl_bench.agents.ddpg import DDPGAgent, DDPGConfig, ddpg_targets
from ldvrl_bench.agents.networks import NetworkConfig
from ldvrl_bench.agents.replay import ReplayBuffer
from ldvrl_runtime.frames import FrameSpec

SPEC = FrameSpec(width=32, height=32, n_frames=2)
SMALL = NetworkConfig(fc_dims=(32, 16), head_hidden=(16,))


def _obs(rng):
    return {"depth_frames": rng.uniform(0, 20, (2, 32, 32)).astype(np.float32),
            "bounding_box": np.array([4, 4, 12, 12], np.float32)}


def _replay(agent: DDPGAgent, n: int = 40) -> ReplayBuffer:
    rng = np.random.default_rng(0)
    rb = ReplayBuffer(100, SPEC, action_shape=(8,))
    rb.start_episode(_obs(rng))
    for t in range(n):
        _, a = agent.random_action(rng)
        rb.add(a, float(rng.uniform(-1, 1)), t == n - 1, _obs(rng))
    return rb


def test_targets_against_a_hand_computed_batch():
    y = ddpg_targets(torch.tensor([1.0, 0.5]), torch.tensor([0.0, 1.0]), torch.tensor([2.0, 7.0]), gamma=0.5)
    torch.testing.assert_close(y, torch.tensor([2.0, 0.5]))


@pytest.mark.parametrize("tau", [0.01, 0.99])
def test_soft_update_follows_eq_7(tau):
    a, b = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    before = copy.deepcopy(b)
    soft_update(b, a, tau)
    for pa, pb, p0 in zip(a.parameters(), b.parameters(), before.parameters(), strict=True):
        torch.testing.assert_close(pb, tau * pa + (1 - tau) * p0)


def test_action_is_argmax_of_clipped_noisy_scores():
    agent = DDPGAgent(DDPGConfig(network=SMALL, exploration_noise=0.5), SPEC)
    rng = np.random.default_rng(0)
    o = _obs(rng)
    for _ in range(20):
        a_env, a_store = agent.act(o, rng)
        assert a_store.shape == (8,) and a_store.dtype == np.float32
        assert np.all(np.abs(a_store) <= 1.0) and a_env == int(np.argmax(a_store))
    a_env, a_store = agent.act(o, rng, exploration=0.0)
    assert a_env == agent.greedy_action(o)
    np.testing.assert_allclose(a_store, agent.scores(o), atol=1e-6)
    counts = np.bincount([agent.random_action(rng)[0] for _ in range(800)], minlength=8)
    assert counts.min() > 60  # warm-up actions are uniform


def test_update_trains_critic_and_actor_and_moves_targets_softly():
    torch.manual_seed(0)
    agent = DDPGAgent(DDPGConfig(network=SMALL, actor_lr=1e-3, critic_lr=1e-3, tau=0.1), SPEC)
    batch = _replay(agent).sample(32, np.random.default_rng(1))
    actor0 = [p.clone() for p in agent.actor.parameters()]
    target0 = [p.clone() for p in agent.target_critic.parameters()]
    first = agent.update(batch)
    for _ in range(30):
        last = agent.update(batch)
    assert last["loss"] < first["loss"]
    assert any(not torch.equal(p, q) for p, q in zip(agent.actor.parameters(), actor0, strict=True))
    assert any(not torch.equal(p, q) for p, q in zip(agent.target_critic.parameters(), target0, strict=True))
    # the actor's step raises Q(s, mu(s)) on the batch
    t = torch.from_numpy
    with torch.no_grad():
        q_before = agent.critic(t(batch.frames), t(batch.bbox), agent.actor(t(batch.frames), t(batch.bbox))).mean()
    for _ in range(5):
        agent.actor_optimizer.zero_grad()
        (-agent.critic(t(batch.frames), t(batch.bbox), agent.actor(t(batch.frames), t(batch.bbox))).mean()).backward()
        agent.actor_optimizer.step()
    with torch.no_grad():
        q_after = agent.critic(t(batch.frames), t(batch.bbox), agent.actor(t(batch.frames), t(batch.bbox))).mean()
    assert q_after > q_before
    assert all(p.requires_grad for p in agent.critic.parameters())


def test_presets_and_validation():
    p = DDPGConfig.paper()
    assert (p.actor_lr, p.critic_lr, p.batch_size, p.tau) == (0.005, 0.005, 64, 0.01)
    assert DDPGConfig.from_dict(DDPGConfig.tuned().to_dict()) == DDPGConfig.tuned()
    assert DDPGConfig(tau=0.99).tau == 0.99  # the literal reading stays available
    for field, value in [("tau", 0.0), ("tau", 1.5), ("actor_lr", -1.0), ("exploration_noise", -0.1),
                         ("gradient_steps", 0)]:
        with pytest.raises(ValueError, match=field):
            DDPGConfig(**{field: value})

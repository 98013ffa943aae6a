import numpy as np
import pytest
import torch
from table_networks import QuadraticCritic, TableActor, hand_batch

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


@pytest.mark.parametrize("tau, want", [(0.01, [0.99 * 2 + 0.01 * 10, 0.99 * -4 + 0.01 * 6]),  # = [2.08, -3.9]
                                       (0.99, [0.01 * 2 + 0.99 * 10, 0.01 * -4 + 0.99 * 6])])  # = [9.92, 5.9]
def test_soft_update_follows_eq_7(tau, want):
    online, target = torch.nn.Linear(1, 2), torch.nn.Linear(1, 2)
    with torch.no_grad():
        online.weight[:] = torch.tensor([[10.0], [6.0]])
        online.bias[:] = torch.tensor([1.0, 1.0])
        target.weight[:] = torch.tensor([[2.0], [-4.0]])
        target.bias[:] = torch.tensor([0.0, 0.0])
    soft_update(target, online, tau)
    torch.testing.assert_close(target.weight[:, 0], torch.tensor(want))
    torch.testing.assert_close(target.bias, torch.tensor([tau, tau]))
    torch.testing.assert_close(online.weight[:, 0], torch.tensor([10.0, 6.0]))  # the online net is not touched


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
    assert all(p.requires_grad for p in agent.critic.parameters())


# One DDPG update on a batch of 2 with closed-form networks (tests/agents/table_networks.py), 2 action scores:
#   s = [0, 1], stored a = [[0.5, -0.5], [1, 0]], r = [1, -2], done = [0, 1], gamma = 0.8, tau = 0.25
#   critic Q(s, a) = b - |a - m[s]|^2 with b = 0, m[0] = [1, -1], m[1] = [0, 0]  (its top is at m[s])
#     Q(s0, a0) = -(0.25 + 0.25) = -0.5, Q(s1, a1) = -1
#   target actor mu'(s2) = [0.2, 0.4]; target critic Q'(s, a) = 0.5 + w[s] . a with w[2] = [1, 2]
#     Q'(s2, mu'(s2)) = 0.5 + 0.2 + 0.8 = 1.5
#   y = [1 + 0.8 * 1.5, -2] = [2.2, -2]; critic loss ((-0.5 - 2.2)^2 + (-1 + 2)^2) / 2 = (7.29 + 1) / 2 = 4.145
#   critic SGD step (lr 0.5) on b only: dL/db = mean(2 (Q - y)) = (-5.4 + 2) / 2 = -1.7 -> b = 0.85
#   actor mu(s0) = [0, 0], mu(s1) = [0.5, 0.5]; actor loss -mean Q(s, mu(s)) with the updated critic:
#     -((0.85 - 2) + (0.85 - 0.5)) / 2 = 0.4
#   actor SGD step (lr 0.1): d loss / d mu(s) = -(1/2) dQ/da = (mu - m) -> mu(s0) = [0.1, -0.1], mu(s1) = [0.45, 0.45]
#     (a sign-flipped actor loss steps away from Q's top: [-0.1, 0.1])
#   soft updates theta' <- 0.25 theta + 0.75 theta': target actor row 0 [0.025, -0.025], row 2 [0.15, 0.3];
#     target critic b' = 0.25 * 0.85 + 0.75 * 0.5 = 0.5875, k' = 0.25 * 1 + 0.75 * 0 = 0.25
ZERO4 = [[0.0, 0.0]] * 4


def _closed_form_agent() -> DDPGAgent:
    agent = DDPGAgent(DDPGConfig(network=SMALL, gamma=0.8, tau=0.25), SPEC, n_actions=2)
    agent.actor = TableActor([[0, 0], [0.5, 0.5], [0, 0], [0, 0]])
    agent.target_actor = TableActor([[0, 0], [0, 0], [0.2, 0.4], [1, 1]]).requires_grad_(False)
    agent.critic = QuadraticCritic(w=ZERO4, m=[[1, -1], [0, 0], [0, 0], [0, 0]], k=1.0, b=0.0)
    agent.target_critic = QuadraticCritic(w=[[0, 0], [0, 0], [1, 2], [3, 3]], m=ZERO4, k=0.0,
                                          b=0.5).requires_grad_(False)
    agent.critic_optimizer = torch.optim.SGD([agent.critic.b], lr=0.5)
    agent.actor_optimizer = torch.optim.SGD(agent.actor.parameters(), lr=0.1)
    return agent


def test_update_against_a_closed_form_critic_and_actor():
    agent = _closed_form_agent()
    batch = hand_batch([0, 1], np.array([[0.5, -0.5], [1.0, 0.0]], np.float32), [1.0, -2.0], [0.0, 1.0], [2, 3])
    out = agent.update(batch)
    assert out["loss"] == pytest.approx(4.145, rel=1e-6)
    assert out["q_mean"] == pytest.approx(-0.75, rel=1e-6)
    assert float(agent.critic.b.detach()) == pytest.approx(0.85, rel=1e-6)
    assert out["actor_loss"] == pytest.approx(0.4, rel=1e-5)
    # the actor step climbs Q: each score moves towards the critic's top m[s]
    np.testing.assert_allclose(agent.actor.scores.detach().numpy(), [[0.1, -0.1], [0.45, 0.45], [0, 0], [0, 0]],
                               rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(agent.target_actor.scores.detach().numpy(),
                               [[0.025, -0.025], [0.1125, 0.1125], [0.15, 0.3], [0.75, 0.75]], rtol=1e-6, atol=1e-7)
    assert float(agent.target_critic.b.detach()) == pytest.approx(0.5875, rel=1e-6)
    assert float(agent.target_critic.k.detach()) == pytest.approx(0.25, rel=1e-6)
    np.testing.assert_allclose(agent.target_critic.w.detach().numpy(), [[0, 0], [0, 0], [0.75, 1.5], [2.25, 2.25]],
                               rtol=1e-6)
    # the critic's other weights got no optimiser step (only b is in its SGD) and grads are back on
    np.testing.assert_array_equal(agent.critic.m.detach().numpy(), [[1, -1], [0, 0], [0, 0], [0, 0]])
    assert all(p.requires_grad for p in agent.critic.parameters())


def test_repeated_actor_steps_reach_the_critics_maximum():
    """Ten more updates on the same batch: mu(s0) goes on towards m[0] = [1, -1] (gradient ascent on Q)."""
    agent = _closed_form_agent()
    batch = hand_batch([0, 1], np.array([[0.5, -0.5], [1.0, 0.0]], np.float32), [1.0, -2.0], [0.0, 1.0], [2, 3])
    for _ in range(10):
        agent.update(batch)
    # each step shrinks mu - m by (1 - 0.1): after 10, |mu(s0) - m[0]| = 0.9^10 = 0.3487 per score
    np.testing.assert_allclose(agent.actor.scores.detach().numpy()[0], [1 - 0.9 ** 10, -(1 - 0.9 ** 10)], rtol=1e-5)


def test_presets_and_validation():
    p = DDPGConfig.paper()
    assert (p.actor_lr, p.critic_lr, p.batch_size, p.tau) == (0.005, 0.005, 64, 0.01)
    assert DDPGConfig.from_dict(DDPGConfig.tuned().to_dict()) == DDPGConfig.tuned()
    assert DDPGConfig(tau=0.99).tau == 0.99  # the literal reading stays available
    for field, value in [("tau", 0.0), ("tau", 1.5), ("actor_lr", -1.0), ("exploration_noise", -0.1),
                         ("gradient_steps", 0)]:
        with pytest.raises(ValueError, match=field):
            DDPGConfig(**{field: value})


def test_presets_pin_every_tuned_value_and_keep_overrides():
    t = DDPGConfig.tuned()
    assert (t.preset, t.actor_lr, t.critic_lr, t.tau, t.max_grad_norm, t.precision, t.network.head_hidden) == (
        "tuned", 1e-4, 1e-3, 0.005, 10.0, "bf16", (256,))
    o = DDPGConfig.tuned(tau=0.1)
    assert (o.tau, o.actor_lr, o.preset) == (0.1, 1e-4, "tuned")
    p = DDPGConfig.paper(tau=0.99, gamma=0.5)
    assert (p.tau, p.gamma, p.actor_lr) == (0.99, 0.5, 0.005)


def test_validation_boundaries_and_both_learning_rates():
    assert DDPGConfig(tau=1.0).tau == 1.0  # (0, 1]: 1 is in
    assert DDPGConfig(exploration_noise=0.0).exploration_noise == 0.0  # >= 0: no noise is allowed
    with pytest.raises(ValueError, match="critic_lr"):
        DDPGConfig(critic_lr=0.0)
    with pytest.raises(ValueError, match=r"^DDPGConfig\.tau must be in \(0, 1\], got 1\.5$"):
        DDPGConfig(tau=1.5)
    with pytest.raises(ValueError, match=r"^DDPGConfig\.exploration_noise must be >= 0, got -0\.1$"):
        DDPGConfig(exploration_noise=-0.1)


def test_optimisers_get_their_own_lr_and_eps_and_the_action_count_reaches_every_net():
    agent = DDPGAgent(DDPGConfig(network=SMALL, actor_lr=1e-4, critic_lr=3e-3, adam_eps=1e-5), SPEC, n_actions=3)
    a, c = agent.actor_optimizer.param_groups[0], agent.critic_optimizer.param_groups[0]
    assert (a["lr"], a["eps"], c["lr"], c["eps"]) == (1e-4, 1e-5, 3e-3, 1e-5)
    rng = np.random.default_rng(0)
    assert agent.scores(_obs(rng)).shape == (3,)
    assert agent.as_policy().n_actions == 3
    q = agent.critic(torch.zeros(1, 2, 32, 32), torch.zeros(1, 4), torch.zeros(1, 3))
    assert q.shape == (1,)
    assert agent.n_updates == 0


def test_random_action_is_uniform_float32_on_the_closed_unit_box():
    agent = DDPGAgent(DDPGConfig(network=SMALL), SPEC)
    rng = np.random.default_rng(0)
    draws = np.stack([agent.random_action(rng)[1] for _ in range(500)])
    assert draws.dtype == np.float32 and draws.shape == (500, 8)
    # U(-1, 1): every draw inside, and 4000 draws reach within 0.01 of both ends (P(miss) = 0.995^4000 ~ 2e-9)
    assert draws.min() >= -1.0 and draws.max() <= 1.0
    assert draws.min() < -0.99 and draws.max() > 0.99
    noisy = agent.act(_obs(rng), rng, 0.5)[1]
    assert noisy.dtype == np.float32


def test_gradient_clipping_scales_both_steps_by_the_hand_computed_norm():
    """The closed-form agent with max_grad_norm 1: each network's whole gradient is scaled to norm 1.

    Critic (dL/dq = q - y: -2.7 at s0, +1.0 at s1) grads over all its parameters:
      b: -2.7 + 1.0 = -1.7;  w[0] = -2.7 * (0.5, -0.5) = (-1.35, 1.35);  w[1] = 1.0 * (1, 0);
      m (dQ/dm = 2k(a - m)): m[0] = -2.7 * (-1, 1) = (2.7, -2.7);  m[1] = 1.0 * (2, 0);
      k (dQ/dk = -|a - m|^2 = -0.5, -1): -2.7 * -0.5 + 1.0 * -1 = 0.35
      |g|^2 = 2.89 + (1.8225 * 2 + 1) + (7.29 * 2 + 4) + 0.1225 = 26.2375
      b <- 0 - 0.5 * (-1.7 / sqrt(26.2375))
    Actor: dL/dmu = (mu - m[s]) (the 1/2 of the mean cancels the 2k): s0 (-1, 1), s1 (0.5, 0.5); |g| = sqrt(2.5)
      mu(s0) <- (0, 0) - 0.1 * (-1, 1) / sqrt(2.5);  mu(s1) <- 0.5 - 0.1 * 0.5 / sqrt(2.5)
    """
    agent = _closed_form_agent()
    object.__setattr__(agent, "config", DDPGConfig(network=SMALL, gamma=0.8, tau=0.25, max_grad_norm=1.0))
    batch = hand_batch([0, 1], np.array([[0.5, -0.5], [1.0, 0.0]], np.float32), [1.0, -2.0], [0.0, 1.0], [2, 3])
    out = agent.update(batch)
    assert out["loss"] == pytest.approx(4.145, rel=1e-6)  # the loss is taken before the step
    assert float(agent.critic.b.detach()) == pytest.approx(0.5 * 1.7 / 26.2375 ** 0.5, rel=1e-5)
    step = 0.1 / 2.5 ** 0.5
    np.testing.assert_allclose(agent.actor.scores.detach().numpy()[:2],
                               [[step, -step], [0.5 - 0.5 * step, 0.5 - 0.5 * step]], rtol=1e-5)
    assert agent.n_updates == 1
    agent.update(batch)
    assert agent.n_updates == 2


@pytest.mark.parametrize("channels_last", [True, False])
def test_channels_last_reaches_every_trained_network(channels_last):
    """channels_last (a speed option, same math) is applied to the actor, the critic and their targets."""
    agent = DDPGAgent(DDPGConfig(network=SMALL, channels_last=channels_last), SPEC)
    for net in (agent.actor, agent.critic, agent.target_actor, agent.target_critic):
        convs = [p for p in net.parameters() if p.dim() == 4]
        assert convs and all(p.is_contiguous(memory_format=torch.channels_last) for p in convs) is channels_last
        # a channels_last conv weight with more than one input channel is not row-major contiguous
        assert any(not p.is_contiguous() for p in convs) is channels_last


@pytest.mark.parametrize("channels_last", [True, False])
def test_update_and_policy_feed_frames_in_the_configured_memory_format(channels_last):
    agent = DDPGAgent(DDPGConfig(network=SMALL, channels_last=channels_last), SPEC)
    assert agent.as_policy().channels_last is channels_last
    seen: list[bool] = []
    for net in (agent.actor, agent.critic, agent.target_actor, agent.target_critic):
        net.register_forward_pre_hook(lambda _m, args: seen.append(not args[0].is_contiguous()))
    agent.update(_replay(agent).sample(8, np.random.default_rng(0)))
    assert len(seen) == 5 and all(s is channels_last for s in seen)  # target actor + critic, critic, actor + critic


@pytest.mark.parametrize("precision", ["bf16", "fp32"])
def test_every_forward_of_an_update_runs_under_the_configured_autocast(precision):
    agent = DDPGAgent(DDPGConfig(network=SMALL, precision=precision), SPEC)
    seen: list[tuple[str, bool]] = []
    for name in ("actor", "critic", "target_actor", "target_critic"):
        getattr(agent, name).register_forward_pre_hook(
            lambda _m, _a, name=name: seen.append((name, torch.is_autocast_enabled("cpu"))))
    agent.update(_replay(agent).sample(8, np.random.default_rng(0)))
    on = precision == "bf16"
    # the targets' forward, the critic step's forward, then the actor step's actor and critic forwards
    assert seen == [("target_actor", on), ("target_critic", on), ("critic", on), ("actor", on), ("critic", on)]

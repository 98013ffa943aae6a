import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from table_networks import TableQ, hand_batch

from ldvrl_bench.agents.dqn import DQNAgent, DQNConfig, dqn_targets, linear_epsilon
from ldvrl_bench.agents.networks import NetworkConfig
from ldvrl_bench.agents.replay import ReplayBuffer
from ldvrl_runtime.frames import FrameSpec

SPEC = FrameSpec(width=32, height=32, n_frames=2)
SMALL = NetworkConfig(fc_dims=(32, 16))


def _replay(n: int = 40, seed: int = 0) -> ReplayBuffer:
    rng = np.random.default_rng(seed)
    rb = ReplayBuffer(100, SPEC)

    def o():
        return {"depth_frames": rng.uniform(0, 20, (2, 32, 32)).astype(np.float32),
                "bounding_box": np.array([4, 4, 12, 12], np.float32)}

    rb.start_episode(o())
    for t in range(n):
        rb.add(int(rng.integers(8)), float(rng.uniform(-1, 1)), t == n - 1, o())
    return rb


def test_update_minimises_the_algorithm_1_loss():
    torch.manual_seed(0)
    agent = DQNAgent(DQNConfig(learning_rate=1e-3, network=SMALL), SPEC)
    batch = _replay().sample(32, np.random.default_rng(1))
    losses = [agent.update(batch)["loss"] for _ in range(60)]
    assert losses[-1] < 0.2 * losses[0]


# A batch of 3 transitions whose Q-values are known (tests/agents/table_networks.py): states 0-2, s' = 3-5.
#   Q(s)   : s0 [0.5, 1, 0] (a=1 -> 1.0), s1 [2, 0, 0] (a=0 -> 2.0), s2 [0, 0, -1] (a=2 -> -1.0)
#   Q(s')  : s3 [0, 5, 1] (argmax 1), s4 [9, 0, 0] (argmax 0), s5 [0, 0, 4] (argmax 2)
#   Q'(s') : s3 [3, 1, 2] (max 3),    s4 [5, 6, 7] (terminal),  s5 [-1, 2, -3] (max 2)
#   r = [1, -1, 0.5], done = [0, 1, 0], gamma = 0.9
ONLINE = [[0.5, 1, 0], [2, 0, 0], [0, 0, -1], [0, 5, 1], [9, 0, 0], [0, 0, 4]]
TARGET = [[0, 0, 0], [0, 0, 0], [0, 0, 0], [3, 1, 2], [5, 6, 7], [-1, 2, -3]]
Q_SA = [1.0, 2.0, -1.0]
# plain:  y = [1 + 0.9 * 3, -1, 0.5 + 0.9 * 2]             = [3.7, -1, 2.3]
# double: y = [1 + 0.9 * Q'(s3, 1), -1, 0.5 + 0.9 * Q'(s5, 2)] = [1.9, -1, -2.2]
Y = {False: [3.7, -1.0, 2.3], True: [1.9, -1.0, -2.2]}
# mse:   plain ((1-3.7)^2 + 3^2 + (-1-2.3)^2) / 3 = (7.29 + 9 + 10.89) / 3 = 9.06
#        double ((1-1.9)^2 + 9 + (-1+2.2)^2) / 3 = (0.81 + 9 + 1.44) / 3 = 3.75
# huber (beta 1: |d| - 0.5 above 1, d^2 / 2 below): plain (2.2 + 2.5 + 2.8) / 3 = 2.5
#        double (0.405 + 2.5 + 0.7) / 3 = 1.201667
LOSS = {("mse", False): 9.06, ("mse", True): 3.75, ("huber", False): 2.5, ("huber", True): 3.605 / 3}


def _table_agent(**cfg) -> DQNAgent:
    agent = DQNAgent(DQNConfig(network=SMALL, gamma=0.9, **cfg), SPEC, n_actions=3)
    agent.q, agent.target_q = TableQ(ONLINE), TableQ(TARGET)
    agent.target_q.requires_grad_(False)
    agent.optimizer = torch.optim.SGD(agent.q.parameters(), lr=1.0)
    return agent


def _table_batch():
    return hand_batch([0, 1, 2], np.array([1, 0, 2], np.int64), [1.0, -1.0, 0.5], [0.0, 1.0, 0.0], [3, 4, 5])


@pytest.mark.parametrize("loss", ["mse", "huber"])
@pytest.mark.parametrize("double_dqn", [False, True])
def test_update_against_hand_computed_targets(double_dqn, loss):
    """Through the agent's own update: Double DQN picks a* with the online net and values it with the target net
    (picking a* with the target net is plain DQN: loss 9.06 instead of 3.75)."""
    agent = _table_agent(double_dqn=double_dqn, loss=loss)
    out = agent.update(_table_batch())
    assert out["loss"] == pytest.approx(LOSS[(loss, double_dqn)], rel=1e-6)
    assert out["q_mean"] == pytest.approx(2.0 / 3.0, rel=1e-6)
    # one SGD step (lr 1) on the mse loss moves each Q(s, a) by -2 (Q(s, a) - y) / 3 towards its target
    table = agent.q.table.detach().numpy()
    if loss == "mse":
        want = [q - 2.0 * (q - y) / 3.0 for q, y in zip(Q_SA, Y[double_dqn], strict=True)]
        np.testing.assert_allclose(table[[0, 1, 2], [1, 0, 2]], want, rtol=1e-6)
    untouched = np.array(ONLINE, np.float32)
    untouched[[0, 1, 2], [1, 0, 2]] = table[[0, 1, 2], [1, 0, 2]]
    np.testing.assert_array_equal(table, untouched)  # only the taken actions' values move; s' rows are fixed
    np.testing.assert_array_equal(agent.target_q.table.detach().numpy(), np.array(TARGET, np.float32))


def test_dqn_targets_function_against_a_hand_computed_batch():
    r = torch.tensor([1.0, -1.0, 0.5])
    done = torch.tensor([0.0, 1.0, 0.0])
    y = dqn_targets(r, done, torch.tensor(TARGET[3:]), 0.9)
    torch.testing.assert_close(y, torch.tensor(Y[False]))
    y2 = dqn_targets(r, done, torch.tensor(TARGET[3:]), 0.9, next_q_online=torch.tensor(ONLINE[3:]))
    torch.testing.assert_close(y2, torch.tensor(Y[True]))


def test_target_network_is_copied_every_m_steps():
    agent = DQNAgent(DQNConfig(target_update_interval=3, network=SMALL), SPEC)
    batch = _replay().sample(16, np.random.default_rng(0))
    agent.update(batch)
    differs = lambda: any(not torch.equal(a, b) for a, b in  # noqa: E731
                          zip(agent.q.parameters(), agent.target_q.parameters(), strict=True))
    assert differs()
    agent.on_train_step(1)
    agent.on_train_step(2)
    assert differs()
    agent.on_train_step(3)
    assert not differs() and agent.n_target_syncs == 1


@pytest.mark.parametrize("opts", [dict(double_dqn=True, loss="huber", max_grad_norm=1.0),
                                  dict(precision="bf16"), dict(channels_last=False)])
def test_update_options_run_and_learn(opts):
    torch.manual_seed(0)
    agent = DQNAgent(DQNConfig(learning_rate=1e-3, network=SMALL, **opts), SPEC)
    batch = _replay().sample(32, np.random.default_rng(1))
    first = agent.update(batch)["loss"]
    for _ in range(40):
        last = agent.update(batch)["loss"]
    assert np.isfinite(last) and last < first


def test_epsilon_greedy_and_schedule():
    agent = DQNAgent(DQNConfig(network=SMALL), SPEC)
    o = {"depth_frames": np.zeros((2, 32, 32), np.float32), "bounding_box": np.zeros(4, np.float32)}
    greedy = agent.greedy_action(o)
    rng = np.random.default_rng(0)
    assert all(agent.act(o, rng, 0.0)[0] == greedy for _ in range(5))
    random_actions = {agent.act(o, rng, 1.0)[0] for _ in range(200)}
    assert random_actions == set(range(8))
    cfg = DQNConfig(eps_start=1.0, eps_end=0.1, exploration_fraction=0.5)
    assert linear_epsilon(cfg, 0, 100) == 1.0
    assert linear_epsilon(cfg, 25, 100) == pytest.approx(0.55)
    assert linear_epsilon(cfg, 50, 100) == pytest.approx(0.1)
    assert linear_epsilon(cfg, 99, 100) == pytest.approx(0.1)


def test_presets_and_validation():
    paper = DQNConfig.paper()
    assert (paper.buffer_size, paper.learning_starts, paper.batch_size, paper.learning_rate) == (
        10_000, 1_000, 64, 0.005)
    assert not paper.double_dqn and paper.loss == "mse" and paper.max_grad_norm is None
    tuned = DQNConfig.tuned()
    assert tuned.preset == "tuned" and tuned.double_dqn and tuned.loss == "huber"
    assert DQNConfig.from_dict(tuned.to_dict()) == tuned
    for field, value in [("learning_rate", 0.0), ("batch_size", 0), ("gamma", 1.5), ("loss", "l1"),
                         ("precision", "fp16"), ("eps_end", 2.0), ("target_update_interval", 0),
                         ("learning_starts", -1), ("max_grad_norm", -1.0)]:
        with pytest.raises(ValueError, match=field):
            DQNConfig(**{field: value})
    with pytest.raises(ValueError, match="preset"):
        DQNConfig.preset_named("best")


def test_bf16_autocast_keeps_the_q_head_in_float32():
    torch.manual_seed(0)
    agent = DQNAgent(DQNConfig(network=NetworkConfig(fc_dims=(32, 16), head_hidden=(8,)), precision="bf16"), SPEC)
    f, b = torch.rand(2, 2, 32, 32), torch.rand(2, 4)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        q_bf16 = agent.q(f, b)
    assert q_bf16.dtype == torch.float32
    with torch.no_grad():
        q_fp32 = agent.q(f, b)
    assert torch.allclose(q_bf16, q_fp32, atol=0.05) and not torch.equal(q_bf16, q_fp32)


def test_stored_terminal_flags():
    from ldvrl_bench.training.loop import stored_terminal

    paper, tuned = DQNConfig.paper(), DQNConfig.tuned()
    success, lost = {"outcome": "success"}, {"outcome": "lost"}
    assert stored_terminal(paper, True, False, success) is True
    assert stored_terminal(tuned, True, False, success) is True
    opt = DQNConfig(success_is_terminal=False)
    assert stored_terminal(opt, True, False, success) is False  # success bootstrapped like a time limit
    assert stored_terminal(opt, True, False, lost) is True
    assert stored_terminal(paper, False, True, {"outcome": "truncated"}) is False
    assert stored_terminal(DQNConfig(timeout_is_terminal=True), False, True, {"outcome": "truncated"}) is True


def test_dqn_and_ddpg_share_one_off_policy_base_and_the_config_rule():
    from ldvrl_bench.agents.common import OffPolicyConfig
    from ldvrl_bench.agents.ddpg import DDPGConfig

    assert issubclass(DQNConfig, OffPolicyConfig) and issubclass(DDPGConfig, OffPolicyConfig)
    # one validation, naming the class it runs for
    for cls in (DQNConfig, DDPGConfig):
        with pytest.raises(ValueError, match=rf"{cls.__name__}\.batch_size must be an integer >= 1"):
            cls(batch_size=0)
        with pytest.raises(ValueError, match=rf"{cls.__name__}\.preset must be one of"):
            cls(preset="best")
    # from_dict: unknown keys named, missing keys defaulted, the nested network rebuilt from lists
    d = DQNConfig.tuned().to_dict()
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['learnig_rate'\]"):
        DQNConfig.from_dict({**d, "learnig_rate": 1.0})
    old_file = {k: v for k, v in d.items() if k != "channels_last"}  # a run file from before the field existed
    old_file["network"] = {"encoder": "stack", "conv_layers": [[16, 5, 4], [32, 3, 2], [64, 3, 1]],
                           "fc_dims": [512, 256, 128], "head_hidden": [256]}
    back = DQNConfig.from_dict(old_file)
    assert back.channels_last is True and back.network == DQNConfig.tuned().network
    assert NetworkConfig.from_dict({"head_hidden": [4]}) == NetworkConfig(head_hidden=(4,))
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['width'\]"):
        NetworkConfig.from_dict({"width": 3})


def test_greedy_action_ties_go_to_the_lowest_id():
    agent = DQNAgent(DQNConfig(network=SMALL), SPEC)
    agent.q = TableQ([[0, 3, 1, 3, 3, 0, 0, 0]])  # state 0 (all-zero frames): actions 1, 3 and 4 tie at 3
    o = {"depth_frames": np.zeros((2, 32, 32), np.float32), "bounding_box": np.zeros(4, np.float32)}
    assert agent.greedy_action(o) == 1
    assert agent.act(o, np.random.default_rng(0), 0.0) == (1, 1)
    frames, bbox = np.zeros((2, 32, 32), np.float32), np.zeros(4, np.float32)
    assert agent.as_policy().act(frames, bbox) == 1


@settings(max_examples=60, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**31 - 1), batch=st.integers(1, 6), n_actions=st.integers(2, 8))
def test_double_targets_never_exceed_plain_ones_and_equal_them_when_the_nets_agree(seed, batch, n_actions):
    """Q'(s', argmax_a Q(s', a)) <= max_a Q'(s', a) always (the over-estimation Double DQN removes); with Q = Q' the
    two targets are the same; a terminal s' gives y = r in both."""
    rng = np.random.default_rng(seed)
    r = torch.tensor(rng.normal(size=batch), dtype=torch.float32)
    done = torch.tensor(rng.integers(0, 2, batch), dtype=torch.float32)
    q_target = torch.tensor(rng.normal(size=(batch, n_actions)), dtype=torch.float32)
    q_online = torch.tensor(rng.normal(size=(batch, n_actions)), dtype=torch.float32)
    plain = dqn_targets(r, done, q_target, 0.9)
    double = dqn_targets(r, done, q_target, 0.9, next_q_online=q_online)
    assert bool(torch.all(double <= plain + 1e-6))
    torch.testing.assert_close(dqn_targets(r, done, q_target, 0.9, next_q_online=q_target.clone()), plain)
    torch.testing.assert_close(plain[done == 1], r[done == 1])
    torch.testing.assert_close(double[done == 1], r[done == 1])


def test_presets_pin_every_tuned_value_and_keep_overrides():
    tuned = DQNConfig.tuned()
    assert (tuned.preset, tuned.learning_rate, tuned.target_update_interval, tuned.double_dqn, tuned.loss,
            tuned.max_grad_norm, tuned.exploration_fraction, tuned.precision, tuned.network.head_hidden) == (
        "tuned", 2.5e-4, 500, True, "huber", 10.0, 0.3, "bf16", (256,))
    # an override replaces one field and leaves the preset's others alone
    t = DQNConfig.tuned(learning_rate=1e-3)
    assert (t.learning_rate, t.loss, t.target_update_interval) == (1e-3, "huber", 500)
    p = DQNConfig.paper(gamma=0.9, target_update_interval=7)
    assert (p.gamma, p.target_update_interval, p.learning_rate) == (0.9, 7, 0.005)


def test_validation_boundaries_are_inclusive_where_documented():
    # accepted exactly at the edges: M = 1, epsilon 0 and 1, exploration_fraction 1
    assert DQNConfig(target_update_interval=1).target_update_interval == 1
    assert (DQNConfig(eps_start=0.0, eps_end=0.0).eps_start, DQNConfig(eps_start=1.0, eps_end=1.0).eps_end) == (
        0.0, 1.0)
    assert DQNConfig(exploration_fraction=1.0).exploration_fraction == 1.0
    for bad in (0.0, 1.5, 2.0):  # (0, 1]: 0 is out, anything above 1 is out
        with pytest.raises(ValueError, match=r"^DQNConfig\.exploration_fraction must be in \(0, 1\], got "
                                             + str(bad) + "$"):
            DQNConfig(exploration_fraction=bad)


def test_epsilon_schedule_never_decays_over_less_than_one_episode():
    # 0.5 * 2 episodes = a 1-episode decay: episode 1 is already at eps_end (1.0 + 1 * (0.1 - 1.0) = 0.1)
    cfg = DQNConfig(eps_start=1.0, eps_end=0.1, exploration_fraction=0.5)
    assert linear_epsilon(cfg, 1, 2) == pytest.approx(0.1)
    # 0.25 * 2 = 0.5 episodes is floored at 1: episode 0 -> 1.0, episode 1 -> 0.1
    cfg = DQNConfig(eps_start=1.0, eps_end=0.1, exploration_fraction=0.25)
    assert (linear_epsilon(cfg, 0, 2), linear_epsilon(cfg, 1, 2)) == (1.0, pytest.approx(0.1))


def test_counters_and_a_non_default_action_count():
    agent = DQNAgent(DQNConfig(target_update_interval=2, network=SMALL, learning_rate=1e-3, adam_eps=1e-6), SPEC,
                     n_actions=3)
    assert (agent.n_updates, agent.n_target_syncs) == (0, 0)
    group = agent.optimizer.param_groups[0]
    assert (group["lr"], group["eps"]) == (1e-3, 1e-6)
    o = {"depth_frames": np.zeros((2, 32, 32), np.float32), "bounding_box": np.zeros(4, np.float32)}
    assert agent.outputs(o).shape == (3,)
    assert agent.as_policy().n_actions == 3
    rb = ReplayBuffer(100, SPEC)
    rng = np.random.default_rng(0)
    rb.start_episode(o)
    for t in range(20):
        rb.add(int(rng.integers(3)), 0.5, t == 19, o)
    batch = rb.sample(8, rng)
    agent.update(batch)
    agent.update(batch)
    agent.update(batch)
    assert agent.n_updates == 3
    for step in range(1, 7):  # syncs at steps 2, 4, 6
        agent.on_train_step(step)
    assert agent.n_target_syncs == 3


@pytest.mark.parametrize("channels_last", [True, False])
def test_channels_last_reaches_the_q_network(channels_last):
    agent = DQNAgent(DQNConfig(network=SMALL, channels_last=channels_last), SPEC)
    for net in (agent.q, agent.target_q):
        convs = [p for p in net.parameters() if p.dim() == 4]
        assert convs and any(not p.is_contiguous() for p in convs) is channels_last


@pytest.mark.parametrize("channels_last", [True, False])
def test_update_and_policy_feed_frames_in_the_configured_memory_format(channels_last):
    agent = DQNAgent(DQNConfig(network=SMALL, channels_last=channels_last), SPEC)
    assert agent.as_policy().channels_last is channels_last
    seen: list[bool] = []
    for net in (agent.q, agent.target_q):  # record, per forward, whether the frames came channels_last
        net.register_forward_pre_hook(lambda _m, args: seen.append(not args[0].is_contiguous()))
    agent.update(_replay().sample(8, np.random.default_rng(0)))
    assert seen and all(s is channels_last for s in seen)


@pytest.mark.parametrize("precision", ["bf16", "fp32"])
def test_both_forwards_of_an_update_run_under_the_configured_autocast(precision):
    agent = DQNAgent(DQNConfig(network=SMALL, precision=precision), SPEC)
    seen: dict[str, bool] = {}
    agent.q.register_forward_pre_hook(lambda _m, _a: seen.__setitem__("online", torch.is_autocast_enabled("cpu")))
    agent.target_q.register_forward_pre_hook(
        lambda _m, _a: seen.__setitem__("target", torch.is_autocast_enabled("cpu")))
    agent.update(_replay().sample(8, np.random.default_rng(0)))
    assert seen == {"online": precision == "bf16", "target": precision == "bf16"}

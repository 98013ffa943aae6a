import numpy as np
import pytest
import torch

from ldvrl_bench.agents.dqn import DQNAgent, DQNConfig, dqn_targets, linear_epsilon
from ldvrl_bench.agents.networks import NetworkConfig
from ldvrl_bench.agents.replay import ReplayBuffer
from ldvrl_runtime.frames import FrameSpec

SPEC = FrameSpec(width=32, height=32, n_frames=2)
SMALL = NetworkConfig(fc_dims=(32, 16))


def test_targets_against_a_hand_computed_batch():
    r = torch.tensor([1.0, -1.0, 0.5])
    done = torch.tensor([0.0, 1.0, 0.0])
    q_next_target = torch.tensor([[0.0, 2.0, 1.0], [5.0, 5.0, 5.0], [-1.0, -3.0, -2.0]])
    y = dqn_targets(r, done, q_next_target, gamma=0.9)
    # y = r + 0.9 * max_a Q'(s', a) unless done
    torch.testing.assert_close(y, torch.tensor([1.0 + 0.9 * 2.0, -1.0, 0.5 + 0.9 * -1.0]))
    # Double DQN: a* from the online net (argmax 2, 0, 1), value from the target net
    q_next_online = torch.tensor([[0.0, 1.0, 3.0], [9.0, 0.0, 0.0], [0.0, 4.0, 1.0]])
    y2 = dqn_targets(r, done, q_next_target, gamma=0.9, next_q_online=q_next_online)
    torch.testing.assert_close(y2, torch.tensor([1.0 + 0.9 * 1.0, -1.0, 0.5 + 0.9 * -3.0]))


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
    # the reported loss is mean (Q(s,a) - y)^2 with y from the (fixed) target network
    with torch.no_grad():
        t = torch.from_numpy
        y = dqn_targets(t(batch.rewards), t(batch.terminated),
                        agent.target_q(t(batch.next_frames), t(batch.next_bbox)), agent.config.gamma)
        q = agent.q(t(batch.frames), t(batch.bbox)).gather(1, t(batch.actions)[:, None]).squeeze(1)
    loss_now = agent.update(batch)["loss"]
    assert loss_now == pytest.approx(float(((q - y) ** 2).mean()), rel=1e-4)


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
    from ldvrl_bench.agents.training import stored_terminal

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

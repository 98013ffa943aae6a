"""Issue 10's DQN options, n-step returns and the dueling head: off by default, exact when on.

The defaults must leave training bit-identical: a run that started before the options existed and the
later seeds of the same study import different versions of this code.
"""

import hashlib

import numpy as np
import pytest
import torch
from table_networks import TableQ, hand_batch

from ldvrl_bench.agents.dqn import DQNAgent, DQNConfig
from ldvrl_bench.agents.networks import NetworkConfig
from ldvrl_bench.runs.config import RunConfig
from ldvrl_bench.runs.model_files import load_model
from ldvrl_bench.training.loop import train
from ldvrl_runtime.frames import FrameSpec

SPEC = FrameSpec(width=32, height=32, n_frames=2)
TINY_ENV = {"width": 32, "height": 32, "n_frames": 2, "max_steps": 20, "success_steps": 15}

def _cpu_flags() -> frozenset[str]:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            line = next(ln for ln in fh if ln.startswith("flags"))
        return frozenset(line.split(":", 1)[1].split())
    except (OSError, StopIteration):
        return frozenset()


#: The platform a golden hash holds on: torch build, torch's CPU capability and whether the CPU has AVX512-BF16
#: (oneDNN picks other fp32 and bf16 kernels with it: two AVX512 hosts of this VM type, with and without it,
#: train the same seed to different bits; the code of commit 5e1df8b does so too).
PLATFORM = (torch.__version__, torch.backends.cpu.get_cpu_capability(), "avx512_bf16" in _cpu_flags())
#: sha256 of the Q-network weights after :func:`_toy_run` with the options at their defaults, recorded with the
#: code of commit 5e1df8b (before n_step / dueling existed) on each platform; bit-exact float results depend on
#: the kernels, so the check runs only on a recorded platform. The first host's flags were not recorded; it gave
#: other bits than the AVX512-BF16 host, so it is listed as the one without.
GOLDEN = {
    ("2.13.0+cpu", "AVX512", False): {"paper": "c21c81833e5a04cc1d96e894f0243b68b9775db760680a627286014c5cf37aa2",
                                      "tuned": "b98411caede52657a44cb6de3247a55df0794e37dedbc375c567884b14ae5098"},
    ("2.13.0+cpu", "AVX512", True): {"paper": "96efe95d7b5bdadea2a82a554b5530aef48ccf43e6c335477b49ceb9e86b17a5",
                                     "tuned": "6d6b06d6f6ff925856b3e3d8e37f8bedd44f75e070c72cc6488bd6bf47bd093f"},
}


def _weights_sha256(agent: DQNAgent) -> str:
    h = hashlib.sha256()
    for k, v in agent.q.state_dict().items():
        h.update(k.encode())
        h.update(v.detach().contiguous().numpy().tobytes())
    return h.hexdigest()


def _toy_run(tmp_path, preset: str, **options) -> DQNAgent:
    """4 toy episodes (~50 updates) of ``preset`` with a tiny network; returns the trained agent."""
    base = DQNConfig.paper if preset == "paper" else DQNConfig.tuned
    cfg = base(learning_starts=30, buffer_size=300, batch_size=8, target_update_interval=20,
               network=NetworkConfig(fc_dims=(16,), head_hidden=(8,) if preset == "tuned" else ()), **options)
    rc = RunConfig(algo="dqn", episodes=4, seed=5, env="toy", env_kwargs=TINY_ENV, torch_threads=1, tensorboard=False)
    out = tmp_path / f"{preset}-{'-'.join(f'{k}{v}' for k, v in options.items()) or 'defaults'}"
    train(rc, cfg, out, progress=False)
    agent, _ = load_model(out / "model.pt")
    assert isinstance(agent, DQNAgent)
    return agent


@pytest.mark.parametrize("preset", ["paper", "tuned"])
def test_defaults_train_bit_identically_to_the_code_before_the_options(tmp_path, preset):
    if PLATFORM not in GOLDEN:
        pytest.skip(f"golden weights recorded on torch / CPU capability / AVX512-BF16 {sorted(GOLDEN)}, not {PLATFORM}")
    assert _weights_sha256(_toy_run(tmp_path, preset)) == GOLDEN[PLATFORM][preset]


@pytest.mark.parametrize("options", [{"n_step": 3}, {"dueling": True}])
def test_each_option_reaches_the_training_loop(tmp_path, options):
    """The same seeded run with the option on ends with other weights (the loop did not drop it), and the
    saved model rebuilds the same network."""
    agent = _toy_run(tmp_path, "tuned", **options)
    assert _weights_sha256(agent) != _weights_sha256(_toy_run(tmp_path, "tuned"))
    for k, v in options.items():
        assert getattr(agent.config, k) == v
    assert (agent.q.value_head is not None) == options.get("dueling", False)


# n-step targets through the agent's own update (tests/agents/table_networks.py):
#   Q(s)   : s0 [0.5, 1, 0] (a=1 -> 1.0), s1 [2, 0, 0] (a=0 -> 2.0)
#   Q'(s') : s2 [3, 1, 2] (max 3),        s3 [5, 6, 7] (max 7)
#   3-step sums R = [3, 6], discounts gamma^k = [0.125, 0.25] (gamma 0.5, k = 3 and 2), done = [0, 1]
#   y = [3 + 0.125 * 3, 6 + 0 (terminal)] = [3.375, 6]
#   mse = ((1 - 3.375)^2 + (2 - 6)^2) / 2 = (5.640625 + 16) / 2 = 10.8203125
#   (with gamma instead of the batch's discounts: y0 = 3 + 0.5 * 3 = 4.5, mse 12.125)
N_ONLINE = [[0.5, 1, 0], [2, 0, 0], [0, 0, 0], [0, 0, 0]]
N_TARGET = [[0, 0, 0], [0, 0, 0], [3, 1, 2], [5, 6, 7]]


def _n_step_table_agent(n_step: int) -> DQNAgent:
    agent = DQNAgent(DQNConfig(network=NetworkConfig(fc_dims=(16,)), gamma=0.5, n_step=n_step), SPEC, n_actions=3)
    agent.q, agent.target_q = TableQ(N_ONLINE), TableQ(N_TARGET)
    agent.target_q.requires_grad_(False)
    agent.optimizer = torch.optim.SGD(agent.q.parameters(), lr=1.0)
    return agent


def _n_step_batch():
    b = hand_batch([0, 1], np.array([1, 0], np.int64), [3.0, 6.0], [0.0, 1.0], [2, 3])
    b.discounts = np.array([0.125, 0.25], np.float32)
    return b


def test_n_step_update_uses_each_transitions_own_discount():
    agent = _n_step_table_agent(3)
    out = agent.update(_n_step_batch())
    assert out["loss"] == pytest.approx(10.8203125, rel=1e-6)
    # one SGD step (lr 1) on the mse moves Q(s, a) by -2 (Q - y) / 2 = -(Q - y): straight onto y
    np.testing.assert_allclose(agent.q.table.detach().numpy()[[0, 1], [1, 0]], [3.375, 6.0], rtol=1e-6)


def test_an_n_step_agent_refuses_one_step_batches_and_the_reverse():
    with pytest.raises(ValueError, match=r"^DQNConfig\.n_step=3 but the batch is one-step: build the replay with "
                                         r"ReplayBuffer\(\.\.\., n_step=3, gamma=0\.5\)$"):
        _n_step_table_agent(3).update(hand_batch([0], np.array([1], np.int64), [1.0], [0.0], [2]))
    with pytest.raises(ValueError, match=r"^DQNConfig\.n_step=1 but the batch is n-step"):
        _n_step_table_agent(1).update(_n_step_batch())


def test_options_are_config_fields_with_defaults_off_and_checked():
    for cfg in (DQNConfig(), DQNConfig.paper(), DQNConfig.tuned()):
        assert cfg.n_step == 1 and cfg.dueling is False
    d = DQNConfig.tuned(n_step=3, dueling=True).to_dict()
    assert DQNConfig.from_dict(d) == DQNConfig.tuned(n_step=3, dueling=True)
    older = {k: v for k, v in DQNConfig.tuned().to_dict().items() if k not in ("n_step", "dueling")}
    assert DQNConfig.from_dict(older) == DQNConfig.tuned()  # a run file from before the options
    for value, shown in [(0, "0"), (2.5, "2.5"), (True, "True")]:
        with pytest.raises(ValueError, match=rf"^DQNConfig\.n_step must be an integer >= 1, got {shown}$"):
            DQNConfig(n_step=value)
    with pytest.raises(ValueError, match=r"^DQNConfig\.dueling must be true or false, got 1$"):
        DQNConfig(dueling=1)  # type: ignore[arg-type]


def test_the_train_command_sets_the_options():
    from ldvrl_bench.runs.config import apply_agent_overrides, parse_assignments

    cfg = apply_agent_overrides(DQNConfig.tuned(), parse_assignments(["n_step=3", "dueling=true"], "--set"))
    assert cfg.n_step == 3 and cfg.dueling is True
    with pytest.raises(ValueError, match=r"DQNConfig\.n_step"):
        apply_agent_overrides(DQNConfig.tuned(), parse_assignments(["n_step=three"], "--set"))


@pytest.mark.parametrize("options", [{"n_step": 3}, {"dueling": True}])
def test_each_option_still_learns_the_toy_credit_assignment_task(tmp_path, options):
    """tests/training/test_training_loop.py's learning test with the option on: with ``reward_delay=1`` no reward
    depends on the current action, so the n-step sums and bootstrap (or the dueling head's Q) must carry the
    credit (measured: success 0.95 / 1.00 and return 23.1 / 26.8 for n_step=3 / dueling, vs 1.00 and 17.0
    without; random play ~16% and return ~4)."""
    from ldvrl_bench.sim.episodes import run_episodes
    from ldvrl_bench.sim.toy_env import ToyTrackingEnv
    from ldvrl_runtime.seeds import eval_env_seed

    env_kwargs = {"reward_delay": 1, "lost_reward": 0.0}
    cfg = DQNConfig.tuned(learning_starts=200, buffer_size=5000, batch_size=32, learning_rate=1e-3,
                          target_update_interval=100, exploration_fraction=0.4, precision="fp32",
                          network=NetworkConfig(fc_dims=(64, 64), head_hidden=(64,)), **options)
    rc = RunConfig(algo="dqn", episodes=40, seed=0, env="toy", env_kwargs=env_kwargs, checkpoint_every=100,
                   tensorboard=False, torch_threads=1)
    train(rc, cfg, tmp_path / "run", progress=False)
    agent, _ = load_model(tmp_path / "run" / "model.pt")
    greedy = run_episodes(agent.policy(), ToyTrackingEnv(**env_kwargs), [eval_env_seed(0, i) for i in range(20)])
    assert np.mean([r["success"] for r in greedy]) >= 0.8
    assert np.mean([r["return"] for r in greedy]) >= 14.0


def test_assignments_are_json_and_none_means_null():
    from ldvrl_bench.runs.config import parse_assignments

    got = parse_assignments(["a=1", "b=true", "c=[1,2]", "d=null", "e=None", "f=none", "g=random"], "--env-set")
    assert got == {"a": 1, "b": True, "c": [1, 2], "d": None, "e": None, "f": None, "g": "random"}
